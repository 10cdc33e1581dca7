"""PlugWatch adapters package (built by its own issue)."""
