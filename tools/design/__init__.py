"""Control design: the LQG/LTR procedure, its analysis and reports, and the calibration of a
vehicle to published data."""
