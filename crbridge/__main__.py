"""``python -m crbridge``: the same as the ``crbridge`` command (see :mod:`crbridge.cli`)."""

from __future__ import annotations

import sys

from crbridge.cli import main

if __name__ == "__main__":
    sys.exit(main())
