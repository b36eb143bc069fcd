"""Utilities blender (METHODS.md section 9 case 5), explicit form.

Two cooling-water streams are mixed::

    Fc  = Fc1 + Fc2
    Tco = (Fc1 Tc1 + Fc2 Tc2) / (Fc1 + Fc2)

With inputs ``Fc1, Fc2`` the RGA element is ``lambda11 = Fc1 / (Fc1 + Fc2)``; with inputs
``phi = Fc1 + Fc2`` and ``mu = Fc1 / (Fc1 + Fc2)`` (:class:`BlenderPhiMu`) it is the identity.
Nominal values (not part of the published case, chosen here): Fc1 = 60 m3/h at Tc1 = 15 degC,
Fc2 = 40 m3/h at Tc2 = 35 degC, so Fc = 100 m3/h, Tco = 23 degC and lambda11 = 0.6.
"""

from __future__ import annotations

import numpy as np

from crbridge_python.model import ExplicitModel, var

__all__ = ["Blender", "BlenderPhiMu"]

_TEMPS = (
    var("Tc1", "degC", 15.0, -20.0, 200.0, "temperature of stream 1 (DV)"),
    var("Tc2", "degC", 35.0, -20.0, 200.0, "temperature of stream 2 (DV)"),
)
_OUTPUTS = (
    var("Fc", "m3/h", description="total flow"),
    var("Tco", "degC", description="mixed temperature"),
)


class Blender(ExplicitModel):
    """Blender with the stream flows as inputs: ``u = [Fc1, Fc2, Tc1, Tc2]``, ``y = [Fc, Tco]``."""

    inputs = (
        var("Fc1", "m3/h", 60.0, 0.0, 120.0, "flow of stream 1 (MV, mid-range)"),
        var("Fc2", "m3/h", 40.0, 0.0, 80.0, "flow of stream 2 (MV, mid-range)"),
        *_TEMPS,
    )
    outputs = _OUTPUTS

    def h(self, u: np.ndarray) -> np.ndarray:
        """``[Fc, Tco]``."""
        fc1, fc2, t1, t2 = u[0], u[1], u[2], u[3]
        fc = fc1 + fc2
        return np.array([fc, (fc1 * t1 + fc2 * t2) / fc])

    def jac_h(self, u: np.ndarray) -> np.ndarray:
        """Analytic ``dh/du``."""
        fc1, fc2, t1, t2 = u[0], u[1], u[2], u[3]
        fc = fc1 + fc2
        return np.array(
            [
                [1.0, 1.0, 0.0, 0.0],
                [fc2 * (t1 - t2) / fc**2, fc1 * (t2 - t1) / fc**2, fc1 / fc, fc2 / fc],
            ]
        )


class BlenderPhiMu(ExplicitModel):
    """Blender with total flow and split as inputs: ``u = [phi, mu, Tc1, Tc2]``, ``y = [Fc, Tco]``."""

    inputs = (
        var("phi", "m3/h", 100.0, 0.0, 200.0, "total flow Fc1 + Fc2 (MV)"),
        var("mu", "", 0.6, 0.0, 1.0, "fraction Fc1 / (Fc1 + Fc2) (MV)"),
        *_TEMPS,
    )
    outputs = _OUTPUTS

    def h(self, u: np.ndarray) -> np.ndarray:
        """``[Fc, Tco]``."""
        phi, mu, t1, t2 = u[0], u[1], u[2], u[3]
        return np.array([phi, mu * t1 + (1.0 - mu) * t2])

    def jac_h(self, u: np.ndarray) -> np.ndarray:
        """Analytic ``dh/du``."""
        _phi, mu, t1, t2 = u[0], u[1], u[2], u[3]
        return np.array([[1.0, 0.0, 0.0, 0.0], [0.0, t1 - t2, mu, 1.0 - mu]])
