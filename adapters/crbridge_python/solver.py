"""Steady-state solver of the Python-model adapter: ``f(x, u) = 0`` for the states x (METHODS.md section 4).

The methods :class:`~crbridge_python.adapter.PythonSession.solve` tries in turn, each from the best
point so far: a damped Newton iteration (:func:`newton`, cheap for small models with an analytic
Jacobian), :func:`scipy.optimize.root` (``"hybr"``, ``"lm"``, ``"krylov"``, ``"df-sane"``,
``"broyden1"``; :func:`root_step`), and for ODE models time integration towards the steady state
followed by ``"hybr"`` (:func:`integrate_to_steady`). :func:`central_differences` is the
finite-difference Jacobian used where a model has no analytic one (METHODS.md section 3).
Tolerances and limits come from the adapter's :class:`~crbridge_python.adapter.PythonOptions`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # pragma: no cover - typing only (the adapter imports this module)
    from crbridge_python.adapter import PythonOptions

__all__ = ["Diverged", "SolveTimeout", "central_differences", "integrate_to_steady", "newton", "root_step"]

Residual = Callable[[np.ndarray], np.ndarray]


class SolveTimeout(Exception):
    """The solve passed its deadline (turned into a ``SimulatorTimeoutError`` by the session)."""


class Diverged(Exception):
    """A method failed outright (time integration broke down); the next method is tried."""


def central_differences(
    func: Residual, v: np.ndarray, nominal: np.ndarray, n_out: int, fd_step: float
) -> np.ndarray:
    """Central finite differences of ``func`` at ``v`` (columns = d func / d v_j).

    The step of column j is ``fd_step * max(|v_j|, |nominal_j|, 1e-3)`` (relative, model units).
    """
    out = np.empty((n_out, v.size))
    scale = np.maximum(np.maximum(np.abs(v), np.abs(nominal)), 1e-3)
    for j in range(v.size):
        h = fd_step * scale[j]
        vp = v.copy()
        vm = v.copy()
        vp[j] += h
        vm[j] -= h
        out[:, j] = (np.asarray(func(vp), dtype=float) - np.asarray(func(vm), dtype=float)) / (2.0 * h)
    return out


def root_step(
    fun: Residual,
    jac: Residual | None,
    x0: np.ndarray,
    method: str,
    options: PythonOptions,
    x_nominal: np.ndarray,
) -> tuple[np.ndarray, int, str]:
    """One root-finding method from ``x0``: ``(x, iterations, message)``; the caller checks ``ftol``.

    ``"newton"`` is :func:`newton`; the others are :func:`scipy.optimize.root` methods (``jac`` is
    passed to ``"hybr"`` and ``"lm"`` only). ``x_nominal`` scales the finite-difference steps.
    """
    if method == "newton":
        return newton(fun, jac, x0, options, x_nominal)
    from scipy.optimize import root

    opts: dict[str, Any]
    if method == "hybr":
        opts = {"xtol": options.xtol, "maxfev": options.max_evaluations}
    elif method == "lm":
        opts = {"xtol": options.xtol, "ftol": 1e-14, "maxiter": options.max_evaluations}
    else:
        opts = {"maxiter": options.max_evaluations, "fatol": options.ftol}
    use_jac = jac if method in ("hybr", "lm") else None
    sol = root(fun, x0, jac=use_jac, method=method, options=opts)
    return np.asarray(sol.x, dtype=float), int(getattr(sol, "nit", 0) or 0), str(sol.message)


def newton(
    fun: Residual,
    jac: Residual | None,
    x0: np.ndarray,
    options: PythonOptions,
    x_nominal: np.ndarray,
) -> tuple[np.ndarray, int, str]:
    """Damped Newton iteration (monotone decrease of the residual's infinity norm).

    Cheap for small models with an analytic Jacobian: no scipy call overhead. Without ``jac`` the
    Jacobian is :func:`central_differences`. Returns the best point reached; the caller checks it
    against ``ftol`` and falls back to the next method.
    """
    ftol = options.ftol
    x = np.array(x0, dtype=float)
    fx = np.asarray(fun(x), dtype=float)
    norm = float(np.abs(fx).max())
    it = 0
    while it < 50:
        if norm <= ftol:
            return x, it, "newton converged"
        it += 1
        jx = jac(x) if jac is not None else central_differences(fun, x, x_nominal, x.size, options.fd_step)
        try:
            dx = np.linalg.solve(jx, -fx)
        except np.linalg.LinAlgError:
            return x, it, f"newton: singular Jacobian at residual norm {norm:.3g}"
        if not np.isfinite(dx).all():
            return x, it, f"newton: non-finite step at residual norm {norm:.3g}"
        lam = 1.0
        for _ in range(20):
            xn = x + lam * dx
            fn = np.asarray(fun(xn), dtype=float)
            nn = float(np.abs(fn).max())
            if nn < norm:  # NaN compares False: the step is halved
                break
            lam *= 0.5
        else:
            return x, it, f"newton: line search failed at residual norm {norm:.3g}"
        x, fx, norm = xn, fn, nn
    return x, it, f"newton: 50 iterations, residual norm {norm:.3g}"


def integrate_to_steady(
    fun: Residual,
    jac: Residual | None,
    x0: np.ndarray,
    deadline: float,
    options: PythonOptions,
    x_nominal: np.ndarray,
    time_unit: str,
) -> tuple[np.ndarray, int, str]:
    """Integrate ``dx/dt = f`` over ``options.integrate_horizon`` (x10 up to five times), then
    ``"hybr"`` from the end point, until the residual is within ``ftol``.

    Raises
    ------
    Diverged
        The integration failed or left finite numbers.
    SolveTimeout
        ``deadline`` (``time.perf_counter()`` seconds) passed.
    """
    from scipy.integrate import solve_ivp

    x = np.array(x0, dtype=float)
    horizon = options.integrate_horizon
    steps = 0
    message = ""
    for _ in range(6):
        sol = solve_ivp(
            lambda _t, z: fun(z),
            (0.0, horizon),
            x,
            method=options.ivp_method,
            jac=(lambda _t, z: jac(z)) if jac is not None else None,
            rtol=options.rtol,
            atol=options.atol,
        )
        steps += int(sol.t.size)
        if not sol.success or not np.all(np.isfinite(sol.y[:, -1])):
            msg = f"time integration failed: {sol.message}"
            raise Diverged(msg)
        x = sol.y[:, -1]
        xs, its, message = root_step(fun, jac, x, "hybr", options, x_nominal)
        steps += its
        fx = fun(xs)
        if np.all(np.isfinite(fx)) and float(np.abs(fx).max()) <= options.ftol:
            return xs, steps, f"integrated to t = {horizon:g} {time_unit}, then hybr: {message}"
        if time.perf_counter() > deadline:
            raise SolveTimeout
        horizon *= 10.0
    return x, steps, f"integration did not line out by t = {horizon / 10:g} {time_unit}"
