"""PlugWatch migrations package (built by its own issue)."""
