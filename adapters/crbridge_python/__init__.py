"""crbridge's built-in adapter for models written in Python, and the bundled case-study models.

* :mod:`crbridge_python.model` -- the three model forms: :class:`ODEModel` (``dx/dt = f(x, u)``),
  :class:`ResidualModel` (``f(x, u) = 0``) and :class:`ExplicitModel` (``y = h(u)``), and :func:`var`.
* :mod:`crbridge_python.adapter` -- :class:`~crbridge_python.adapter.PythonAdapter` (registered as
  ``python`` in the entry-point group ``crbridge.adapters``).
* :mod:`crbridge_python.models` -- PG CSTR, two CSTRs, utilities blender, distillation column
  (docs/models.md).
"""

from __future__ import annotations

from crbridge_python.model import ExplicitModel, ODEModel, PythonModel, ResidualModel, Var, var

__all__ = ["ExplicitModel", "ODEModel", "PythonModel", "ResidualModel", "Var", "var"]
