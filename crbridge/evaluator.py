"""C&R metrics as a fast, reusable objective for design-optimisation loops and sweeps.

An :class:`Evaluator` keeps one simulator session warm between calls: ``evaluate(design)`` sets the
design parameters (reactor volume, bypass fraction, column diameter ...), re-runs the perturbation
study from the previous design's converged state (METHODS.md section 4) and returns documented
scalar metrics (METHODS.md section 7). Repeated designs come from a cache keyed by the design, the
study and the model file's hash. :func:`sweep` evaluates many designs in-process, on a process pool
or on a Dask cluster (``distributed.Client.get_executor()``) and returns a DataFrame; a failing
design is recorded with its error and never stops the sweep.

Metrics (all from the scaled gains; inputs scaled by their allowed changes, METHODS.md section 2):

``dc_ss``
    Worst-direction steady-state disturbance cost ``max_{|d|=1} ||P(0)^-1 Pd(0) d||_2``
    = the largest singular value of ``P(0)^-1 Pd(0)``.
``dc_ss[<mv>]``
    Worst-direction steady-state ``|u_k|`` for each MV: the 2-norm of row k of ``P(0)^-1 Pd(0)``
    (exactly the maximum of the direction sweep of a DC map, for any number of disturbances).
``w_saturation``
    Lowest frequency (rad per model time unit) at which any MV's worst-direction ``|u_k(jw)|``
    exceeds 1, searched on the evaluator's frequency grid; ``0.0`` when it already exceeds 1 at
    steady state, ``NaN`` when it never does on the grid. Needs a dynamic model: the exact
    ``C (sI - A)^-1 B + D`` when the adapter gives a Jacobian, else the steady gains only (then the
    value is ``0.0`` or ``NaN``); the ``dynamics`` column says which.
``rga_number``, ``niederlinski``, ``pairing``
    Of the recommended pairing (:func:`crbridge.recommend_pairing`); ``NaN``/empty when no pairing
    is feasible (``feasible_pairing`` false).
``condition_number``
    Of the scaled ``P(0)``.
``<output>``
    Steady-state values of the outputs named in ``report`` (e.g. ``conversion``), model units.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import time
from collections.abc import Iterable, Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from crbridge.adapter import ReopenSpec, Session
from crbridge.errors import ConvergenceError, CrbridgeError, SingularGainError, ValidationError
from crbridge.study import Study

__all__ = ["Evaluator", "EvaluatorConfig", "clear_worker_cache", "sweep", "worst_direction_cost"]


def worst_direction_cost(G: np.ndarray) -> np.ndarray:
    """Worst real-direction ``|u_k|`` per MV for ``u = -G d``, ``|d|_2 = 1`` (METHODS.md section 7).

    Parameters
    ----------
    G
        ``P^-1 Pd`` (real ``(nu, nd)`` or complex ``(nw, nu, nd)``), scaled inputs.

    Returns
    -------
    numpy.ndarray
        ``(nu,)`` or ``(nw, nu)``: for a row ``r = a + j b`` the maximum over real unit ``d`` of
        ``|r d|`` is ``sqrt(lambda_max(a a^T + b b^T))``; for a real row it is ``||r||_2``. This is the
        maximum of the direction sweep ``d(phi) = [cos phi, sin phi]`` of a DC map, without the grid.
    """
    G = np.asarray(G)
    if not np.iscomplexobj(G):
        return np.linalg.norm(G, axis=-1)
    a, b = G.real, G.imag
    # M_k = a_k a_k^T + b_k b_k^T for every frequency and MV: (..., nu, nd, nd)
    M = a[..., :, None] * a[..., None, :] + b[..., :, None] * b[..., None, :]
    lam = np.linalg.eigvalsh(M)[..., -1]
    return np.sqrt(np.maximum(lam, 0.0))


def _design_key(design: Mapping[str, float], salt: str) -> str:
    text = json.dumps({k: float(v) for k, v in sorted(design.items())}, sort_keys=True)
    return hashlib.sha256((salt + text).encode()).hexdigest()


@dataclass(frozen=True)
class EvaluatorConfig:
    """Everything needed to build an :class:`Evaluator` in another process (picklable).

    Attributes
    ----------
    study
        The study as a plain dict (:meth:`crbridge.study.Study.to_dict`).
    report
        Names of model variables whose steady values are returned as metrics.
    w
        Frequency grid for ``w_saturation`` (rad per model time unit).
    isolate
        Run the session in an isolated worker process (``None``: on for FMUs).
    call_timeout
        Seconds per simulator call when isolated.
    """

    study: Mapping[str, Any]
    report: tuple[str, ...] = ()
    w: tuple[float, ...] = tuple(np.logspace(-4, 2, 121).tolist())
    isolate: bool | None = None
    call_timeout: float = 120.0

    def key(self) -> str:
        """Stable hash of the configuration (worker caches)."""
        text = json.dumps(
            {"study": self.study, "report": self.report, "w": self.w, "isolate": self.isolate},
            sort_keys=True,
            default=str,
        )
        return hashlib.sha256(text.encode()).hexdigest()


@dataclass
class _CacheStats:
    hits: int = 0
    misses: int = 0
    evaluations: dict[str, int] = field(default_factory=lambda: {"model": 0})


class Evaluator:
    """Reusable C&R objective: ``evaluate(design) -> metrics`` with a warm simulator session.

    Parameters
    ----------
    study
        The perturbation study (MVs, DVs, CVs, allowed changes) as a :class:`~crbridge.study.Study`
        or a dict. ``study.model`` names the model; the design parameters are set on its session.
    report
        Model variables whose steady-state values are returned too (e.g. ``["conversion"]``).
    w
        Frequencies for ``w_saturation`` in rad per model time unit (default ``1e-4 .. 1e2``,
        121 points).
    isolate
        Run the simulator in a separate worker process with a per-call timeout, so a crash or hang
        costs one design, not the loop (:class:`crbridge.isolation.IsolatedSession`). ``None``
        (default): on for FMUs, off otherwise.
    call_timeout
        Seconds allowed per simulator call when isolated.
    cache
        Return repeated designs from a cache keyed by design, study and model hash.

    Examples
    --------
    >>> ev = Evaluator(study, report=["conversion"])            # doctest: +SKIP
    >>> ev.evaluate({"V": 1.135})["dc_ss"]                      # doctest: +SKIP
    """

    def __init__(
        self,
        study: Study | Mapping[str, Any],
        *,
        report: Sequence[str] = (),
        w: Sequence[float] | np.ndarray | None = None,
        isolate: bool | None = None,
        call_timeout: float = 120.0,
        cache: bool = True,
    ) -> None:
        self.study = study if isinstance(study, Study) else Study.from_dict(study)
        if self.study.model is None:
            msg = "the evaluator's study names no model (key 'model')"
            raise ValidationError(msg, key="model", value=None, expected="a model reference")
        self.report = tuple(report)
        grid = np.logspace(-4, 2, 121) if w is None else np.asarray(w, dtype=float)
        if grid.ndim != 1 or grid.size == 0 or np.any(~np.isfinite(grid)) or np.any(grid <= 0):
            msg = f"w must be a non-empty 1-D array of positive frequencies, got {w!r}"
            raise ValidationError(msg, key="w", value=w, expected="positive frequencies (rad/time unit)")
        self.w = np.sort(grid)
        self.call_timeout = float(call_timeout)
        self.use_cache = cache
        self._cache: dict[str, dict[str, Any]] = {}
        self.stats = _CacheStats()
        self.adapter_name = self._adapter_name()
        self.isolate = (self.adapter_name == "fmu") if isolate is None else bool(isolate)
        from crbridge.perturb import _file_hash

        self.model_hash = _file_hash(self.study.model) or str(self.study.model)
        self._salt = hashlib.sha256(
            (self.model_hash + json.dumps(self.study.to_dict(), sort_keys=True, default=str)).encode()
        ).hexdigest()
        self._session: Session | None = None

    # --- configuration ------------------------------------------------------------------------
    def _adapter_name(self) -> str:
        if self.study.adapter:
            return self.study.adapter
        from crbridge.plugins import default_registry

        return default_registry().choose(self.study.model)

    def config(self) -> EvaluatorConfig:
        """The picklable recipe of this evaluator (for worker processes)."""
        return EvaluatorConfig(
            study=self.study.to_dict(),
            report=self.report,
            w=tuple(float(x) for x in self.w),
            isolate=self.isolate,
            call_timeout=self.call_timeout,
        )

    @classmethod
    def from_config(cls, config: EvaluatorConfig) -> Evaluator:
        """Build an evaluator from :meth:`config` (in a worker process)."""
        return cls(
            config.study,
            report=config.report,
            w=np.asarray(config.w),
            isolate=config.isolate,
            call_timeout=config.call_timeout,
        )

    # --- session --------------------------------------------------------------------------------
    @property
    def session(self) -> Session:
        """The warm session (opened on first use)."""
        if self._session is None:
            if self.isolate:
                from crbridge.isolation import IsolatedSession

                spec = ReopenSpec(
                    adapter=self.adapter_name, ref=self.study.model, options=dict(self.study.adapter_options)
                )
                self._session = IsolatedSession(spec, call_timeout=self.call_timeout)
            else:
                from crbridge.execution import open_session

                self._session = open_session(
                    self.study.model, self.adapter_name, dict(self.study.adapter_options)
                )
        return self._session

    def reset(self) -> None:
        """Close the session; the next evaluation starts from a freshly opened model."""
        if self._session is not None:
            self._session.close()
            self._session = None

    def close(self) -> None:
        """Release the simulator session (idempotent)."""
        self.reset()

    def __enter__(self) -> Evaluator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- evaluation -----------------------------------------------------------------------------
    def evaluate(self, design: Mapping[str, float]) -> dict[str, Any]:
        """C&R metrics of one design (see the module docstring for their definitions).

        Parameters
        ----------
        design
            Model parameter (or fixed input) values by name, model units, e.g. ``{"V": 1.2}``.

        Returns
        -------
        dict
            The metrics, plus ``seconds`` (wall time), ``model_evaluations`` and ``cached``.

        Raises
        ------
        CrbridgeError
            Whatever the study raised (unknown parameter, non-convergence, simulator crash ...).
        """
        design = {str(k): float(v) for k, v in dict(design).items()}
        key = _design_key(design, self._salt)
        if self.use_cache and key in self._cache:
            self.stats.hits += 1
            return {**self._cache[key], "cached": True}
        self.stats.misses += 1
        t0 = time.perf_counter()
        from crbridge.perturb import run_study

        session = self.session
        if design:
            session.set_values(design)
        result = run_study(self.study, session=session)
        metrics = self._metrics(result, session)
        n_eval = int(result.provenance.get("model_evaluations", 0))
        self.stats.evaluations["model"] += n_eval
        metrics.update(seconds=time.perf_counter() - t0, model_evaluations=n_eval)
        if self.use_cache:
            self._cache[key] = metrics
        return {**metrics, "cached": False}

    __call__ = evaluate

    def _metrics(self, result: Any, session: Session) -> dict[str, Any]:
        # Plain arrays on this hot path: the labelled DataFrames cost more than the study itself.
        from crbridge.analysis.pairing import niederlinski, recommend_pairing

        mvs, dvs, outputs = list(result.manipulated), list(result.disturbances), list(result.outputs)
        by = {c.input: np.asarray(c.gain, dtype=float) for c in result.columns}
        for name in (*mvs, *dvs):
            if by[name].size != len(outputs) or not np.all(np.isfinite(by[name])):
                msg = f"study {result.name!r} has no gains for input {name!r}: {result.failures}"
                raise ConvergenceError(msg, variable=name)
        P0 = np.column_stack([by[n] * result.allowed_change[n] for n in mvs])
        out: dict[str, Any] = {}
        sv = np.linalg.svd(P0, compute_uv=False)
        out["condition_number"] = float(sv[0] / sv[-1]) if sv[-1] > 0 else math.inf
        if len(mvs) == 1:
            out.update(pairing=f"{outputs[0]}-{mvs[0]}", feasible_pairing=True)
            out.update(rga_number=0.0, niederlinski=1.0)
        else:
            frame = pd.DataFrame(P0, index=outputs, columns=mvs)
            best = recommend_pairing(frame).iloc[0]
            feasible = bool(best["feasible"])
            out["feasible_pairing"] = feasible
            out["pairing"] = str(best["pairing"]) if feasible else ""
            out["rga_number"] = float(best["rga_number_ss"]) if feasible else math.nan
            out["niederlinski"] = float(niederlinski(frame, list(best["pairs"]))) if feasible else math.nan
        if dvs:
            if sv[-1] == 0 or sv[0] / sv[-1] > 1e12:
                msg = (
                    f"scaled P(0) of study {result.name!r} ({len(outputs)}x{len(mvs)}) is singular "
                    f"(condition number {out['condition_number']:.3g}); no disturbance cost"
                )
                raise SingularGainError(msg, matrix="P(0)", shape=P0.shape, cond=out["condition_number"])
            Pd0 = np.column_stack([by[n] * result.allowed_change[n] for n in dvs])
            G0 = np.linalg.solve(P0, Pd0)
            per_mv = worst_direction_cost(G0)
            out["dc_ss"] = float(np.linalg.svd(G0, compute_uv=False)[0])
            for name, value in zip(mvs, per_mv, strict=True):
                out[f"dc_ss[{name}]"] = float(value)
            out["w_saturation"], out["dynamics"] = self._saturation(result, mvs, dvs, per_mv)
        if self.report:
            values = session.get_array(list(self.report))
            out.update({name: float(v) for name, v in zip(self.report, values, strict=True)})
        return out

    def _saturation(
        self, result: Any, mvs: list[str], dvs: list[str], per_mv_ss: np.ndarray
    ) -> tuple[float, str]:
        """Lowest frequency where a worst-direction |u_k(jw)| exceeds 1 (exact C (sI-A)^-1 B + D)."""
        if np.any(per_mv_ss > 1.0):
            return 0.0, "steady"
        j = result.jacobian
        if j is None:
            return math.nan, "gains"
        inputs, outputs = list(j["inputs"]), list(j["outputs"])
        rows = [outputs.index(o) for o in result.outputs]
        cols = [inputs.index(n) for n in (*mvs, *dvs)]
        scale = np.array([result.allowed_change[n] for n in (*mvs, *dvs)])
        nx = len(j["states"])
        A = np.asarray(j["A"], dtype=float).reshape(nx, nx)
        B = np.asarray(j["B"], dtype=float).reshape(nx, len(inputs))[:, cols] * scale
        C = np.asarray(j["C"], dtype=float).reshape(len(outputs), nx)[rows]
        D = np.asarray(j["D"], dtype=float).reshape(len(outputs), len(inputs))[rows][:, cols] * scale
        s = 1j * self.w
        G = np.broadcast_to(D.astype(complex), (s.size, *D.shape))
        if nx:  # exact C (sI - A)^-1 B + D, (nw, ny, nu + nd)
            X = np.linalg.solve(s[:, None, None] * np.eye(nx) - A, np.broadcast_to(B, (s.size, *B.shape)))
            G = C @ X + D
        nu = len(mvs)
        cost = worst_direction_cost(np.linalg.solve(G[:, :, :nu], G[:, :, nu:]))
        over = np.any(cost > 1.0, axis=-1)
        return (float(self.w[np.argmax(over)]) if over.any() else math.nan), "state_space"


# --- sweeps --------------------------------------------------------------------------------------
_WORKER_EVALUATORS: dict[str, Evaluator] = {}


def clear_worker_cache() -> None:
    """Close and forget the evaluators a worker process keeps between sweep chunks."""
    for ev in _WORKER_EVALUATORS.values():
        ev.close()
    _WORKER_EVALUATORS.clear()


def _designs(
    designs: Iterable[Mapping[str, float]] | Mapping[str, Sequence[float]] | pd.DataFrame,
) -> list[dict]:
    if isinstance(designs, pd.DataFrame):
        return [{str(k): float(v) for k, v in row.items()} for _, row in designs.iterrows()]
    if isinstance(designs, Mapping):  # a grid: every combination of the listed values
        names = list(designs)
        values = [list(np.atleast_1d(np.asarray(designs[n], dtype=float))) for n in names]
        return [dict(zip(names, map(float, combo), strict=True)) for combo in itertools.product(*values)]
    out = []
    for i, d in enumerate(designs):
        if not isinstance(d, Mapping):
            msg = f"design {i} is {d!r}; expected a mapping of parameter name to value"
            raise ValidationError(msg, key=f"designs[{i}]", value=d, expected="mapping")
        out.append({str(k): float(v) for k, v in d.items()})
    return out


def _run_chunk(evaluator: Evaluator, designs: list[dict[str, float]]) -> list[dict[str, Any]]:
    """Evaluate a chunk from a fresh session, recording failures instead of raising."""
    evaluator.reset()  # every chunk starts from the same state, so chunking never changes results
    rows = []
    for design in designs:
        try:
            rows.append({**design, **evaluator.evaluate(design), "error": ""})
        except CrbridgeError as err:
            rows.append({**design, "error": f"{type(err).__name__}: {err}"})
            evaluator.reset()  # the session may be in any state after a failure
    return rows


def _worker_chunk(config: EvaluatorConfig, designs: list[dict[str, float]]) -> list[dict[str, Any]]:
    key = config.key()
    ev = _WORKER_EVALUATORS.get(key)
    if ev is None:
        ev = _WORKER_EVALUATORS[key] = Evaluator.from_config(config)
    return _run_chunk(ev, designs)


def sweep(
    evaluator: Evaluator | Study | Mapping[str, Any],
    designs: Iterable[Mapping[str, float]] | Mapping[str, Sequence[float]] | pd.DataFrame,
    *,
    executor: Executor | None = None,
    chunk_size: int = 16,
    progress: bool = False,
    **options: Any,
) -> pd.DataFrame:
    """Evaluate many designs; return one row per design (inputs, metrics, ``error``).

    Parameters
    ----------
    evaluator
        An :class:`Evaluator`, or a study (then ``options`` build the evaluator).
    designs
        A list of ``{parameter: value}`` dicts, a DataFrame (one design per row), or a grid
        ``{parameter: [values]}`` (every combination).
    executor
        ``None`` (in this process), a ``ProcessPoolExecutor``, or Dask's
        ``distributed.Client.get_executor()``. Each worker keeps its own warm evaluator.
    chunk_size
        Designs per task. Every chunk starts from a freshly opened model and warm-starts within
        itself, in-process and in workers alike, so the results do not depend on the executor.
    progress
        Show a tqdm progress bar (per chunk).
    **options
        :class:`Evaluator` keyword options when ``evaluator`` is a study.

    Returns
    -------
    pandas.DataFrame
        Designs in the given order; ``error`` is empty for a good design and names the exception
        and its message for a failed one (its metric columns are NaN).
    """
    ev = evaluator if isinstance(evaluator, Evaluator) else Evaluator(evaluator, **options)
    items = _designs(designs)
    if chunk_size < 1:
        msg = f"chunk_size must be >= 1, got {chunk_size}"
        raise ValidationError(msg, key="chunk_size", value=chunk_size, expected=">= 1")
    chunks = [items[i : i + chunk_size] for i in range(0, len(items), chunk_size)]
    from tqdm.auto import tqdm

    bar = tqdm(total=len(items), disable=not progress, desc="sweep", unit="design")
    rows: list[dict[str, Any]] = []
    try:
        if executor is None:
            for chunk in chunks:
                rows.extend(_run_chunk(ev, chunk))
                bar.update(len(chunk))
        else:
            config = ev.config()
            futures = [executor.submit(_worker_chunk, config, chunk) for chunk in chunks]
            for fut, chunk in zip(futures, chunks, strict=True):
                try:
                    rows.extend(fut.result())
                except Exception as err:
                    text = f"{type(err).__name__}: {err}"
                    rows.extend({**d, "error": f"worker failed: {text}"} for d in chunk)
                bar.update(len(chunk))
    finally:
        bar.close()
    frame = pd.DataFrame(rows)
    frame.attrs["chunk_size"] = chunk_size
    frame.attrs["executor"] = type(executor).__name__ if executor is not None else "in-process"
    return frame
