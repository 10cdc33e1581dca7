"""The root of PlugWatch's exceptions outside the model.

``service`` and ``adapters`` each keep a small hierarchy under :class:`PlugWatchError`, so a
caller that runs both (the CLI, a test) can catch one class. ``model`` keeps its own root
(``model.ModelError``): it imports nothing of ours.
"""

from __future__ import annotations


class PlugWatchError(Exception):
    """Root of the service's and the adapters' exceptions."""
