"""``python -m cli``: the same as the ``plugwatch`` console script."""

import sys

from cli import main

sys.exit(main())
