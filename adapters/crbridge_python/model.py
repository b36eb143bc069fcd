"""Base classes for models written in Python (residual, explicit and ODE forms).

A model is a small class that declares its variables and gives its equations as functions of
plain numpy arrays, so that the :class:`~crbridge_python.adapter.PythonAdapter` can solve it fast:

* :class:`ODEModel` -- ``dx/dt = f(x, u)``, outputs ``y = g(x, u)``. The steady state solves
  ``f(x, u) = 0``; the same ``f`` is integrated for dynamic stepping (METHODS.md section 3).
* :class:`ResidualModel` -- algebraic ``f(x, u) = 0`` for unknowns ``x`` with outputs ``g(x, u)``
  (no dynamics).
* :class:`ExplicitModel` -- ``y = h(u)``, no unknowns at all (e.g. the utilities blender).

``u`` is the vector of **all** inputs in declaration order: the model does not distinguish
manipulated variables from disturbances (the study does, METHODS.md section 1). Design parameters
(``V``, ``N``...) are plain instance attributes, declared in :attr:`PythonModel.parameters`, given
as keyword arguments to the constructor, and changed between solves with
``session.set_values({"V": 1.2})`` when declared tunable.

Example
-------
>>> import numpy as np
>>> class Tank(ODEModel):
...     inputs = (var("q", "m3/min", 1.0, 0.0, 5.0),)
...     states = (var("h", "m", 1.0, 0.0),)
...     outputs = (var("h_out", "m"),)
...     parameters = (var("A", "m2", 2.0, 0.0),)
...     def f(self, x, u):
...         return np.array([(u[0] - np.sqrt(x[0])) / self.A])
...     def g(self, x, u):
...         return np.array([x[0]])
>>> Tank(A=3.0).A
3.0
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

__all__ = ["ExplicitModel", "ODEModel", "PythonModel", "ResidualModel", "Var", "var"]


@dataclass(frozen=True)
class Var:
    """Declaration of one model variable.

    Attributes
    ----------
    name
        Unique variable name.
    unit
        Unit string (``"m3/h"``, ``"degC"`` ...).
    nominal
        Nominal value in ``unit``: the default for inputs and parameters, the initial guess for
        states/unknowns; ``None`` for outputs.
    lower, upper
        Declared bounds in ``unit``; inputs outside them are refused.
    description
        One line of text.
    tunable
        For parameters: may change between solves (``False``: only when the model is opened,
        e.g. a number of trays that changes the state dimension).
    """

    name: str
    unit: str = ""
    nominal: float | None = None
    lower: float = -np.inf
    upper: float = np.inf
    description: str = ""
    tunable: bool = True


def var(
    name: str,
    unit: str = "",
    nominal: float | None = None,
    lower: float = -np.inf,
    upper: float = np.inf,
    description: str = "",
    *,
    tunable: bool = True,
) -> Var:
    """Declare a model variable (shorthand for :class:`Var`).

    Parameters
    ----------
    name, unit, nominal, lower, upper, description, tunable
        See :class:`Var`.
    """
    return Var(name, unit, nominal, float(lower), float(upper), description, tunable)


class PythonModel:
    """Common base of the three model forms. Do not subclass directly; use one of the forms.

    Class (or instance) attributes
    ------------------------------
    inputs : tuple[Var, ...]
        Inputs ``u`` in the order the equations receive them.
    states : tuple[Var, ...]
        States / unknowns ``x`` (empty for :class:`ExplicitModel`). ``nominal`` is the initial guess.
    outputs : tuple[Var, ...]
        Outputs ``y`` in the order :meth:`g` (or :meth:`h`) returns them.
    parameters : tuple[Var, ...]
        Design parameters, stored as instance attributes of the same name.
    time_unit : str
        Time unit of the dynamics (``"min"`` for the bundled models).

    Declarations may depend on parameters: build them in ``__init__`` after calling
    ``super().__init__(**parameters)`` (the distillation column does this for its N trays).
    """

    #: ``"ode"``, ``"residual"`` or ``"explicit"`` (set by the form classes).
    form: ClassVar[str] = ""
    inputs: tuple[Var, ...] = ()
    states: tuple[Var, ...] = ()
    outputs: tuple[Var, ...] = ()
    parameters: tuple[Var, ...] = ()
    time_unit: str = "min"

    def __init__(self, **parameters: Any) -> None:
        from crbridge.errors import UnknownVariableError, close_matches

        known = {p.name: p for p in type(self).parameters}
        for p in known.values():
            setattr(self, p.name, p.nominal)
        for key, value in parameters.items():
            if key not in known:
                matches = close_matches(key, known)
                hint = f"; did you mean {', '.join(map(repr, matches))}?" if matches else ""
                msg = f"model {type(self).__name__} has no parameter {key!r}{hint} (known: {sorted(known)})"
                raise UnknownVariableError(msg, variable=key, matches=matches)
            setattr(self, key, value)

    # --- optional hooks shared by all forms --------------------------------------------------
    def holdups(self, x: np.ndarray, u: np.ndarray, y: np.ndarray) -> dict[str, Any]:
        """Holdup data at a steady state (``crbridge.holdups`` objects keyed by part name).

        Return ``NotImplemented`` (the default) when the model has none; the adapter then
        raises :class:`~crbridge.errors.CapabilityError` for this model.
        """
        return NotImplemented

    def on_parameters_changed(self) -> None:
        """Called after tunable parameters were changed through the session (default: nothing)."""

    @classmethod
    def ref(cls) -> str:
        """The importable ``"module:Class"`` reference of this model class."""
        return f"{cls.__module__}:{cls.__qualname__}"


class ResidualModel(PythonModel):
    """Algebraic model: unknowns ``x`` satisfy ``f(x, u) = 0``; outputs ``y = g(x, u)``.

    Implement :meth:`f` and :meth:`g`; optionally :meth:`jac_f` and :meth:`jac_g` (analytic
    Jacobians, used by the solver and by :meth:`Session.jacobian`; finite differences otherwise).
    """

    form: ClassVar[str] = "residual"

    def f(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Residuals (or time derivatives for :class:`ODEModel`), shape ``(n_states,)``."""
        raise NotImplementedError

    def g(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Outputs, shape ``(n_outputs,)``, in the order of :attr:`outputs`."""
        raise NotImplementedError

    def jac_f(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Analytic ``(df/dx, df/du)``, shapes ``(n_x, n_x)`` and ``(n_x, n_u)``.

        Return ``NotImplemented`` (the default) to let the adapter use finite differences.
        """
        return NotImplemented

    def jac_g(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Analytic ``(dg/dx, dg/du)``, shapes ``(n_y, n_x)`` and ``(n_y, n_u)``, or ``NotImplemented``."""
        return NotImplemented


class ODEModel(ResidualModel):
    """Dynamic model ``dx/dt = f(x, u)`` (time in :attr:`time_unit`), outputs ``y = g(x, u)``.

    The steady state solves ``f(x, u) = 0`` (with time integration as the last fallback), and
    :meth:`~crbridge.adapter.Session.start_dynamic` / ``advance`` integrate the same ``f``.
    """

    form: ClassVar[str] = "ode"


class ExplicitModel(PythonModel):
    """Explicit model ``y = h(u)`` without unknowns (pure gains, mixers, splitters).

    Implement :meth:`h`; optionally :meth:`jac_h`.
    """

    form: ClassVar[str] = "explicit"

    def h(self, u: np.ndarray) -> np.ndarray:
        """Outputs, shape ``(n_outputs,)``, in the order of :attr:`outputs`."""
        raise NotImplementedError

    def jac_h(self, u: np.ndarray) -> np.ndarray:
        """Analytic ``dh/du``, shape ``(n_y, n_u)``, or ``NotImplemented`` (the default)."""
        return NotImplemented
