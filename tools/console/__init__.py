"""The operator's ground station on the MAVLink link: the scenario player and the interactive
console."""
