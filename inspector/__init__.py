"""priorlens.inspector: the viser app, the pure scene builders, exporters and the CLI."""
