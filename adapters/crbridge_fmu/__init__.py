"""crbridge's FMU adapter: FMI 2.0 / 3.0 FMUs through fmpy (fmpy and ctypes stay in this package).

* :class:`~crbridge_fmu.adapter.FMUAdapter` -- registered as ``fmu`` (entry point).
* :class:`~crbridge_fmu.session.FMUSession` -- one instantiated FMU; steady state by Newton (ME)
  or line-out (CS), snapshots, exact Jacobians from directional derivatives, dynamic stepping.
* :class:`~crbridge_fmu.options.FMUOptions` -- the validated options.

Importing this package does not import fmpy; opening an FMU does. See docs/fmu-adapter.md.
"""

from __future__ import annotations

from crbridge_fmu.adapter import FMUAdapter

__all__ = ["FMUAdapter"]
