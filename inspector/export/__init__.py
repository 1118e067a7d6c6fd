"""Exporters of an inspection: Rerun recordings, viser recordings, video and the static site."""
