"""PlugWatch service package (built by its own issue)."""
