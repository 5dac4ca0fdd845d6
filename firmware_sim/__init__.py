"""finhil firmware_sim package (see DESIGN.md)."""
