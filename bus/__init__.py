"""finhil bus package (see DESIGN.md)."""
