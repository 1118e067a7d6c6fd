"""The synthetic driving world: layout, assets, ray-cast rendering, presets and log generation."""
