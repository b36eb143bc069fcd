"""Propylene-glycol CSTR (docs/models.md section 1; METHODS.md section 9 case 4).

Hydrolysis of propylene oxide in a CSTR. States ``x = [C, T]`` (PO concentration, kmol/m3;
temperature, degC); inputs ``u = [qw, F_PO, T0]`` (water feed, m3/h; PO feed, kmol/h; feed
temperature, degC); outputs ``[T_out, C_out, conversion, q_out]`` (q_out: outflow, m3/min).
Rates in the published model are per hour; the equations below are divided by 60 so that time is
in **minutes**::

    dC/dt = [F_PO/V - C (q0 + qw)/V - k(T) C^2] / 60
    dT/dt = [k(T) C^2 (-dH) V - (q0 + qw)(T - T0) cP] / (V cP) / 60
    k(T)  = k0 exp(-E / (R (T + 273.2)))

At ``qw = 8 m3/h`` the reactor has three steady states (near 25, 44 and 62 degC, the middle one
open-loop unstable): :func:`steady_states` finds all of them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from crbridge_python.model import ODEModel, var
from crbridge_python.models.pg_kinetics import KINETIC_PARAMETERS, rate_constant, rate_constant_and_slope

__all__ = ["KINETIC_PARAMETERS", "PGCSTR", "SteadyState", "rate_constant", "steady_states"]


class PGCSTR(ODEModel):
    """The propylene-glycol CSTR of docs/models.md section 1 (time in minutes).

    Parameters (constructor keywords, instance attributes)
    -------------------------------------------------------
    V : float
        Reactor volume, m3 (default 1.135; tunable).
    k0, E, R, dH, q0, cP
        Kinetics and physical properties, see
        :data:`crbridge_python.models.pg_kinetics.KINETIC_PARAMETERS`.
    """

    inputs = (
        var("qw", "m3/h", 5.325, 0.0, 10.65, "water feed (MV, mid-range: allowed change 5.325)"),
        var("F_PO", "kmol/h", 18.712, 0.0, 1000.0, "propylene-oxide feed (DV, +-50 %)"),
        var("T0", "degC", 23.9, -50.0, 200.0, "feed temperature (DV, +-5 degC)"),
    )
    states = (
        var("C", "kmol/m3", 0.06, 0.0, description="PO concentration in the reactor"),
        var("T", "degC", 82.4, description="reactor temperature"),
    )
    outputs = (
        var("T_out", "degC", description="reactor temperature (CV)"),
        var("C_out", "kmol/m3", description="PO concentration"),
        var("conversion", "", description="PO conversion 1 - C (q0 + qw) / F_PO"),
        var("q_out", "m3/min", description="reactor outflow (q0 + qw) / 60 (holdup flow)"),
    )
    parameters = (
        var("V", "m3", 1.135, 1e-6, 1e3, "reactor volume"),
        *KINETIC_PARAMETERS,
    )

    V: float
    k0: float
    E: float
    R: float
    dH: float
    q0: float
    cP: float

    def f(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Time derivatives ``[dC/dt (kmol/m3/min), dT/dt (degC/min)]``."""
        C, T = x[0], x[1]
        qw, F_PO, T0 = u[0], u[1], u[2]
        V, cP = self.V, self.cP
        q = self.q0 + qw
        k, _ = rate_constant_and_slope(T, self.k0, self.E, self.R)
        r = k * C * C
        return np.array(
            [
                (F_PO / V - C * q / V - r) / 60.0,
                (r * (-self.dH) * V - q * (T - T0) * cP) / (V * cP) / 60.0,
            ]
        )

    def g(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Outputs ``[T_out (degC), C_out (kmol/m3), conversion (-), q_out (m3/min)]``."""
        C, T = x[0], x[1]
        q = self.q0 + u[0]
        return np.array([T, C, 1.0 - C * q / u[1], q / 60.0])

    def jac_f(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Analytic ``(A, B)`` per minute; B columns follow ``[qw, F_PO, T0]`` (METHODS.md section 3)."""
        C, T = x[0], x[1]
        qw, _F_PO, T0 = u[0], u[1], u[2]
        V, cP, mdH = self.V, self.cP, -self.dH
        q = self.q0 + qw
        k, dk = rate_constant_and_slope(T, self.k0, self.E, self.R)
        a = np.array(
            [
                [(-q / V - 2.0 * k * C) / 60.0, -dk * C * C / 60.0],
                [2.0 * k * C * mdH / cP / 60.0, (dk * C * C * mdH / cP - q / V) / 60.0],
            ]
        )
        b = np.array(
            [
                [-C / V / 60.0, 1.0 / V / 60.0, 0.0],
                [-(T - T0) / V / 60.0, 0.0, q / V / 60.0],
            ]
        )
        return a, b

    def jac_g(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Analytic ``(C, D)`` of the outputs."""
        C = x[0]
        qw, F_PO = u[0], u[1]
        q = self.q0 + qw
        c = np.array([[0.0, 1.0], [1.0, 0.0], [-q / F_PO, 0.0], [0.0, 0.0]])
        d = np.array(
            [
                [0.0, 0.0, 0.0],
                [0.0, 0.0, 0.0],
                [-C / F_PO, C * q / F_PO**2, 0.0],
                [1.0 / 60.0, 0.0, 0.0],
            ]
        )
        return c, d

    def holdups(self, x: np.ndarray, u: np.ndarray, y: np.ndarray) -> dict[str, Any]:
        """One perfectly mixed vessel "reactor": volume V (m3), flow (q0 + qw)/60 (m3/min)."""
        from crbridge.holdups import VesselHoldup

        return {"reactor": VesselHoldup(volume_m3=self.V, flow_m3_per_min=(self.q0 + u[0]) / 60.0)}

    def steady_states(
        self, qw: float = 8.0, F_PO: float = 18.712, T0: float = 23.9, **kwargs: Any
    ) -> list[SteadyState]:
        """All steady states at the given inputs with this instance's parameters.

        See :func:`steady_states` (same keywords).
        """
        params = {p.name: getattr(self, p.name) for p in self.parameters}
        return steady_states(qw=qw, F_PO=F_PO, T0=T0, parameters=params, **kwargs)


@dataclass(frozen=True)
class SteadyState:
    """One steady state of the PG CSTR.

    Attributes
    ----------
    C
        PO concentration, kmol/m3.
    T
        Temperature, degC.
    conversion
        PO conversion (-).
    stable
        Whether it is open-loop stable (both eigenvalues of A in the left half plane).
    eigenvalues
        Eigenvalues of A, 1/min.
    """

    C: float
    T: float
    conversion: float
    stable: bool
    eigenvalues: tuple[complex, ...]


def steady_states(
    qw: float = 8.0,
    F_PO: float = 18.712,
    T0: float = 23.9,
    *,
    parameters: dict[str, float] | None = None,
    T_max: float = 250.0,
    n_scan: int = 4000,
) -> list[SteadyState]:
    """Find **all** steady states of the PG CSTR by scanning the temperature.

    At steady state the mass balance gives ``C(T)`` as the positive root of
    ``k(T) V C^2 + q C - F_PO = 0`` (q = q0 + qw); substituting it in the energy balance leaves
    one equation in T, ``k C^2 (-dH) V - q (T - T0) cP = 0``. Its sign changes on a grid of
    ``n_scan`` temperatures from T0 to ``T_max`` (degC) bracket the roots, which are then
    refined with Brent's method. Each root is classified by the eigenvalues of the Jacobian A.

    Parameters
    ----------
    qw, F_PO, T0
        Water feed (m3/h), PO feed (kmol/h), feed temperature (degC).
    parameters
        Overrides of the model parameters (V, k0, E, R, dH, q0, cP).
    T_max
        Upper end of the scan, degC.
    n_scan
        Number of grid points.

    Returns
    -------
    list of SteadyState
        Sorted by temperature. At ``qw = 8`` there are three (about 25, 44 and 62 degC, the
        middle one unstable).
    """
    from scipy.optimize import brentq

    model = PGCSTR(**(parameters or {}))
    q = model.q0 + qw

    def conc(T: np.ndarray | float) -> np.ndarray | float:
        kV = rate_constant(T, model.k0, model.E, model.R) * model.V
        return 2.0 * F_PO / (q + np.sqrt(q * q + 4.0 * kV * F_PO))  # stable form of the + root

    def heat(T: np.ndarray | float) -> np.ndarray | float:
        C = conc(T)
        k = rate_constant(T, model.k0, model.E, model.R)
        return k * C * C * (-model.dH) * model.V - q * (T - T0) * model.cP

    grid = np.linspace(T0, T_max, n_scan)
    with np.errstate(over="ignore"):
        values = heat(grid)
    u = np.array([qw, F_PO, T0])
    out: list[SteadyState] = []
    for i in np.flatnonzero(np.sign(values[:-1]) * np.sign(values[1:]) <= 0):
        if values[i] == 0.0 and i > 0 and values[i - 1] == 0.0:
            continue
        T = float(grid[i]) if values[i] == 0.0 else float(brentq(heat, grid[i], grid[i + 1], xtol=1e-13))
        C = float(conc(T))
        x = np.array([C, T])
        eig = np.linalg.eigvals(model.jac_f(x, u)[0])
        out.append(
            SteadyState(
                C=C,
                T=T,
                conversion=1.0 - C * q / F_PO,
                stable=bool(np.all(eig.real < 0)),
                eigenvalues=tuple(complex(e) for e in eig),
            )
        )
    return out
