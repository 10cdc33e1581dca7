"""Benchmarks of the PlugWatch model (not part of the shipped package; nothing imports it)."""
