"""Analysis of telemetry recordings: reading MCAP, metrics, timing, plots, layouts."""
