"""The HIL session: run configuration, participants on one simulated clock, scenarios, summaries
and the controller comparison."""
