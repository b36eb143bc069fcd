"""crbridge-jsonsim: worked example of a third-party crbridge adapter (see docs/adapters.md).

The adapter lives in :mod:`crbridge_jsonsim.adapter`, the simulator program it drives in
:mod:`crbridge_jsonsim.server`. Importing this package does not start anything.
"""

from __future__ import annotations

from crbridge_jsonsim.adapter import JsonSimAdapter, case_path

__all__ = ["JsonSimAdapter", "case_path"]
