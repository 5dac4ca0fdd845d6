"""finhil firmware_sim: the vehicle's two computers — the fin controller (image, integer
compensator step, gain scheduling, application, CAN node) and the command computer (operator
failsafes, MAVLink endpoint, OP_CMD/OP_PARAM); docs/architecture.md maps them."""
