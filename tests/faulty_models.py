"""Python models that misbehave on purpose, for the fault-isolation tests (issue 9).

They are ordinary models of the Python adapter; the misbehaviour is keyed to input values so a
study or sweep can hit it on one run and not on the others.
"""

from __future__ import annotations

import os
import time

import numpy as np
from crbridge_python.model import ExplicitModel, var

CRASH_AT = 13.0  # u == 13 aborts the process (as a segfaulting native simulator would)
HANG_AT = 17.0  # u == 17 never returns
RAISE_AT = 19.0  # u == 19 raises inside the model
NAN_AT = 23.0  # u == 23 returns NaN


class Faulty(ExplicitModel):
    """y = 2 u + d, except at the poisoned values of u above."""

    inputs = (var("u", "", 1.0, -100.0, 100.0), var("d", "", 0.0, -100.0, 100.0))
    outputs = (var("y", ""),)

    def h(self, u: np.ndarray) -> np.ndarray:
        value = float(u[0])
        if value == CRASH_AT:
            os.abort()
        if value == HANG_AT:
            time.sleep(3600)
        if value == RAISE_AT:
            raise RuntimeError("model blew up on purpose")
        if value == NAN_AT:
            return np.array([np.nan])
        return np.array([2.0 * value + float(u[1])])
