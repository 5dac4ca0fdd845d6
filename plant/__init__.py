"""finhil plant: the nonlinear NSRDC 2510 submarine, vehicle files, trim and linearization."""
