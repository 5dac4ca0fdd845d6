"""finhil bus: the CAN database (the one definition of every frame), codecs with E2E checks,
transports, the lockstep SYNC protocol and bus load."""
