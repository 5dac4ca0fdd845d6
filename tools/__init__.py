"""finhil tools: the engineer's bench (design, firmware build, console, telemetry, the CLI)."""
