"""Propylene-glycol kinetics shared by the PG reactors (docs/models.md sections 1 and 2).

The single-CSTR model (:mod:`crbridge_python.models.pg_cstr`) and the two CSTRs in series
(:mod:`crbridge_python.models.two_cstr`) use the same second-order hydrolysis of propylene oxide,
``r = k(T) C^2`` with the Arrhenius rate constant ``k(T) = k0 exp(-E / (R (T + 273.2)))``
(m3/(kmol h), T in degC), and the same physical properties. They live here once.
"""

from __future__ import annotations

import math

import numpy as np

from crbridge_python.model import Var, var

__all__ = ["KINETIC_PARAMETERS", "rate_constant", "rate_constant_and_slope"]

#: Kinetic and physical parameters shared by the PG reactors (cases.json ``pg_cstr.parameters``).
KINETIC_PARAMETERS: tuple[Var, ...] = (
    var("k0", "m3/(kmol h)", 3.294e26, 0.0, description="pre-exponential factor"),
    var("E", "kJ/kmol", 155600.0, 0.0, description="activation energy"),
    var("R", "kJ/(kmol K)", 8.314, 0.0, description="gas constant"),
    var("dH", "kJ/kmol", -90000.0, description="heat of reaction (negative: exothermic)"),
    var("q0", "m3/h", 2.556, 0.0, description="volumetric flow of the organic feed"),
    var("cP", "kJ/(m3 K)", 3558.0, 0.0, description="volumetric heat capacity"),
)


def rate_constant(T: float | np.ndarray, k0: float, E: float, R: float) -> float | np.ndarray:
    """Arrhenius rate constant ``k(T) = k0 exp(-E / (R (T + 273.2)))``, m3/(kmol h); ``T`` in degC."""
    return k0 * np.exp(-E / (R * (T + 273.2)))


def rate_constant_and_slope(T: float, k0: float, E: float, R: float) -> tuple[float, float]:
    """``(k(T), dk/dT)`` at one temperature: m3/(kmol h) and m3/(kmol h K); ``T`` in degC.

    ``dk/dT = k E / (R (T + 273.2)^2)``, the temperature sensitivity in the analytic Jacobians
    (METHODS.md section 3).
    """
    Tk = T + 273.2
    k = k0 * math.exp(-E / (R * Tk))
    return k, k * E / (R * Tk * Tk)
