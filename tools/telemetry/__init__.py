"""The telemetry tap: every CAN frame and MAVLink packet of a run, recorded for the rerun viewer."""
