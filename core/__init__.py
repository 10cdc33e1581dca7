"""The words every layer of PlugWatch shares: channels, sources, time, the drive, limits, errors.

``core`` sits at the bottom beside ``model``: it imports nothing of ours, so ``adapters`` and
``service`` can both use it without reaching into each other (see docs/architecture.md).
"""
