"""The shipped campaign files (data), found by name: `finhil campaign coefficient-tolerance`."""
