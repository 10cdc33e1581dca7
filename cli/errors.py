"""The CLI's own exception: bad input reported on one line with exit code 2."""

from __future__ import annotations

from core.errors import PlugWatchError

EXIT_USAGE = 2
"""Exit code of every bad input, bad setting or refused command"""


class CliError(PlugWatchError):
    """A bad input given on the command line (a file that cannot be read, a bad JSON)."""
