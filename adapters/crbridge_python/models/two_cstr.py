"""Two propylene-glycol CSTRs in series (docs/models.md section 2).

Same kinetics and physical properties as :mod:`crbridge_python.models.pg_cstr`
(:mod:`crbridge_python.models.pg_kinetics`). Each reactor is
14 ft3 at 85 % liquid (V1 = V2 = 0.336970 m3). The organic feed (F_PO in q0, temperature T0) and
water qw1 enter reactor 1; its effluent (q1 = q0 + qw1) and water qw2 enter reactor 2
(q2 = q1 + qw2). Time in minutes::

    dC1/dt = [(F_PO - C1 q1)/V1 - k(T1) C1^2] / 60
    dT1/dt = [k(T1) C1^2 (-dH) V1 - q1 (T1 - T0) cP] / (V1 cP) / 60
    dC2/dt = [(C1 q1 - C2 q2)/V2 - k(T2) C2^2] / 60
    dT2/dt = [k(T2) C2^2 (-dH) V2 - q1 (T2 - T1) cP - qw2 (T2 - T0) cP] / (V2 cP) / 60

The nominal initial guess (C1 = 0.3, T1 = 80, C2 = 0.05, T2 = 80) leads to the hot branch
(T1 about 89.3 degC, T2 about 83.6 degC).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from crbridge_python.model import ODEModel
from crbridge_python.model import var as _var
from crbridge_python.models.pg_kinetics import KINETIC_PARAMETERS, rate_constant_and_slope

__all__ = ["REACTOR_VOLUME_M3", "TwoCSTR"]

#: 14 ft3 at 85 % liquid, m3.
REACTOR_VOLUME_M3: float = 14 * 0.0283168466 * 0.85


class TwoCSTR(ODEModel):
    """Two PG CSTRs in series (docs/models.md section 2), time in minutes.

    Parameters (constructor keywords, instance attributes)
    -------------------------------------------------------
    V1, V2 : float
        Reactor volumes, m3 (default 0.336970 each; tunable).
    k0, E, R, dH, q0, cP
        As in :class:`~crbridge_python.models.pg_cstr.PGCSTR`.
    """

    inputs = (
        _var("qw1", "m3/h", 4.5, 0.0, 9.0, "water feed to reactor 1 (MV, mid-range)"),
        _var("qw2", "m3/h", 0.825, 0.0, 1.65, "water feed to reactor 2 (MV, mid-range)"),
        _var("F_PO", "kmol/h", 18.712, 0.0, 1000.0, "propylene-oxide feed (DV, +-50 %)"),
        _var("T0", "degC", 23.9, -50.0, 200.0, "feed temperature of all feeds (DV, +-5 degC)"),
    )
    states = (
        _var("C1", "kmol/m3", 0.3, 0.0, description="PO concentration, reactor 1"),
        _var("T1", "degC", 80.0, description="temperature, reactor 1"),
        _var("C2", "kmol/m3", 0.05, 0.0, description="PO concentration, reactor 2"),
        _var("T2", "degC", 80.0, description="temperature, reactor 2"),
    )
    outputs = (
        _var("T1_out", "degC", description="temperature of reactor 1 (CV)"),
        _var("T2_out", "degC", description="temperature of reactor 2 (CV)"),
        _var("C2_out", "kmol/m3", description="PO concentration leaving reactor 2"),
        _var("conversion", "", description="overall PO conversion 1 - C2 q2 / F_PO"),
        _var("q1_out", "m3/min", description="outflow of reactor 1 q1 / 60 (holdup flow)"),
        _var("q2_out", "m3/min", description="outflow of reactor 2 q2 / 60 (holdup flow)"),
    )
    parameters = (
        _var("V1", "m3", REACTOR_VOLUME_M3, 1e-6, 1e3, "volume of reactor 1"),
        _var("V2", "m3", REACTOR_VOLUME_M3, 1e-6, 1e3, "volume of reactor 2"),
        *KINETIC_PARAMETERS,
    )

    V1: float
    V2: float
    k0: float
    E: float
    R: float
    dH: float
    q0: float
    cP: float

    def _k(self, T: float) -> tuple[float, float]:
        return rate_constant_and_slope(T, self.k0, self.E, self.R)

    def f(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Time derivatives per minute, order ``[C1, T1, C2, T2]``."""
        C1, T1, C2, T2 = x[0], x[1], x[2], x[3]
        qw1, qw2, F_PO, T0 = u[0], u[1], u[2], u[3]
        V1, V2, cP, mdH = self.V1, self.V2, self.cP, -self.dH
        q1 = self.q0 + qw1
        q2 = q1 + qw2
        k1, _ = self._k(T1)
        k2, _ = self._k(T2)
        r1, r2 = k1 * C1 * C1, k2 * C2 * C2
        return np.array(
            [
                ((F_PO - C1 * q1) / V1 - r1) / 60.0,
                (r1 * mdH * V1 - q1 * (T1 - T0) * cP) / (V1 * cP) / 60.0,
                ((C1 * q1 - C2 * q2) / V2 - r2) / 60.0,
                (r2 * mdH * V2 - q1 * (T2 - T1) * cP - qw2 * (T2 - T0) * cP) / (V2 * cP) / 60.0,
            ]
        )

    def g(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Outputs ``[T1_out, T2_out (degC), C2_out (kmol/m3), conversion (-), q1_out, q2_out (m3/min)]``."""
        q1 = self.q0 + u[0]
        q2 = q1 + u[1]
        return np.array([x[1], x[3], x[2], 1.0 - x[2] * q2 / u[2], q1 / 60.0, q2 / 60.0])

    def jac_f(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Analytic ``(A, B)`` per minute; B columns follow ``[qw1, qw2, F_PO, T0]``."""
        C1, T1, C2, T2 = x[0], x[1], x[2], x[3]
        qw1, qw2, _F_PO, T0 = u[0], u[1], u[2], u[3]
        V1, V2, cP, mdH = self.V1, self.V2, self.cP, -self.dH
        q1 = self.q0 + qw1
        q2 = q1 + qw2
        k1, dk1 = self._k(T1)
        k2, dk2 = self._k(T2)
        a = np.zeros((4, 4))
        a[0, 0] = -q1 / V1 - 2 * k1 * C1
        a[0, 1] = -dk1 * C1 * C1
        a[1, 0] = 2 * k1 * C1 * mdH / cP
        a[1, 1] = dk1 * C1 * C1 * mdH / cP - q1 / V1
        a[2, 0] = q1 / V2
        a[2, 2] = -q2 / V2 - 2 * k2 * C2
        a[2, 3] = -dk2 * C2 * C2
        a[3, 1] = q1 / V2
        a[3, 2] = 2 * k2 * C2 * mdH / cP
        a[3, 3] = dk2 * C2 * C2 * mdH / cP - (q1 + qw2) / V2
        b = np.zeros((4, 4))
        b[0, 0] = -C1 / V1
        b[0, 2] = 1.0 / V1
        b[1, 0] = -(T1 - T0) / V1
        b[1, 3] = q1 / V1
        b[2, 0] = (C1 - C2) / V2
        b[2, 1] = -C2 / V2
        b[3, 0] = -(T2 - T1) / V2
        b[3, 1] = -(T2 - T0) / V2
        b[3, 3] = qw2 / V2
        return a / 60.0, b / 60.0

    def jac_g(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Analytic ``(C, D)`` of the outputs."""
        C2 = x[2]
        F_PO = u[2]
        q2 = self.q0 + u[0] + u[1]
        c = np.zeros((6, 4))
        c[0, 1] = c[1, 3] = c[2, 2] = 1.0
        c[3, 2] = -q2 / F_PO
        d = np.zeros((6, 4))
        d[3, 0] = d[3, 1] = -C2 / F_PO
        d[3, 2] = C2 * q2 / F_PO**2
        d[4, 0] = d[5, 0] = d[5, 1] = 1.0 / 60.0
        return c, d

    def holdups(self, x: np.ndarray, u: np.ndarray, y: np.ndarray) -> dict[str, Any]:
        """Two mixed vessels: "reactor1" (V1, q1/60) and "reactor2" (V2, q2/60); m3 and m3/min."""
        from crbridge.holdups import VesselHoldup

        q1 = self.q0 + u[0]
        q2 = q1 + u[1]
        return {
            "reactor1": VesselHoldup(volume_m3=self.V1, flow_m3_per_min=q1 / 60.0),
            "reactor2": VesselHoldup(volume_m3=self.V2, flow_m3_per_min=q2 / 60.0),
        }
