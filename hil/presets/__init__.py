"""Preset data files (TOML): robots, controllers, scenarios."""
