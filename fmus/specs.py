"""Variable tables of the project's FMUs (one :class:`ModelSpec` per model).

The tables are the single source of the FMI 2.0 and FMI 3.0 ``modelDescription.xml`` files and of
the generated C header ``model_vars.h`` (value references, start values, kinds), so the XML and
the binary cannot disagree. The equations themselves live in the ``model_<name>.c`` files and
follow docs/models.md exactly.

Layout: every variable occupies ``size`` consecutive elements of one flat array of doubles; the
element index is the FMI 2.0 value reference, and the element index of an array's first element
is its FMI 3.0 value reference. Element 0 is the independent variable ``time`` (minutes).
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["MODELS", "ModelSpec", "Var"]

#: causalities of :class:`Var` (``state`` and ``derivative`` are FMI "local" continuous variables)
KINDS = ("independent", "input", "parameter", "state", "derivative", "output", "local")


@dataclass(frozen=True)
class Var:
    """One (scalar or array) variable of an FMU.

    Attributes
    ----------
    name
        Name as in docs/models.md (arrays: the base name, e.g. ``x``; FMI 2.0 scalars are ``x[1]``..).
    kind
        One of ``independent``, ``input``, ``parameter``, ``state``, ``derivative``, ``output``, ``local``.
    start
        Start value (a number, or one number per element for arrays); required for inputs,
        parameters and states, absent for calculated variables.
    unit
        Unit string (declared in ``UnitDefinitions``).
    description
        Free text.
    size
        Number of elements (1: scalar).
    derivative_of
        For ``kind="derivative"``: name of the state variable.
    """

    name: str
    kind: str
    start: float | tuple[float, ...] | None = None
    unit: str | None = None
    description: str = ""
    size: int = 1
    derivative_of: str | None = None
    min: float | None = None
    max: float | None = None

    def starts(self) -> list[float] | None:
        """Start values per element, or None."""
        if self.start is None:
            return None
        if isinstance(self.start, tuple):
            if len(self.start) != self.size:
                msg = f"variable {self.name}: {len(self.start)} start values for {self.size} elements"
                raise ValueError(msg)
            return [float(s) for s in self.start]
        return [float(self.start)] * self.size


@dataclass(frozen=True)
class ModelSpec:
    """An FMU of the project: its C source, variable table and metadata.

    Attributes
    ----------
    name
        Model identifier (also the FMU file stem and the shared-library name).
    description
        Model description text (states the directional-derivative method honestly).
    source
        The model's C file in the ``fmus/`` folder (provides ``model_eval``).
    variables
        The variable table (``time`` first).
    cs_max_step
        Largest internal RK4 sub-step of Co-Simulation ``doStep`` (minutes).
    defines
        Extra preprocessor definitions for the compiler.
    stop_time, step_size
        ``DefaultExperiment`` (minutes).
    """

    name: str
    description: str
    source: str
    variables: tuple[Var, ...]
    cs_max_step: float = 0.01
    defines: dict[str, str] = field(default_factory=dict)
    stop_time: float = 60.0
    step_size: float = 0.1


TIME = Var("time", "independent", unit="min", description="simulation time")

_PG = ModelSpec(
    name="pg_cstr",
    description=(
        "Propylene-glycol CSTR (crbridge docs/models.md section 1). Time in minutes. "
        "Analytic directional derivatives (hand-written forward mode). Co-Simulation: fixed-step "
        "classical RK4, internal step <= 0.01 min."
    ),
    source="model_pg_cstr.c",
    variables=(
        TIME,
        Var("qw", "input", 5.325, "m3/h", "water feed flow", min=0.0, max=10.65),
        Var("F_PO", "input", 18.712, "kmol/h", "propylene-oxide feed"),
        Var("T0", "input", 23.9, "degC", "feed temperature"),
        Var("V", "parameter", 1.135, "m3", "reactor volume (fixed: change through re-initialisation)"),
        Var("C", "state", 0.06, "kmol/m3", "propylene-oxide concentration"),
        Var("T", "state", 82.4, "degC", "reactor temperature"),
        Var("der(C)", "derivative", unit="kmol/(m3.min)", derivative_of="C"),
        Var("der(T)", "derivative", unit="degC/min", derivative_of="T"),
        Var("T_out", "output", unit="degC", description="reactor temperature"),
        Var("C_out", "output", unit="kmol/m3", description="propylene-oxide concentration"),
        Var("conversion", "output", unit="1", description="1 - C (q0 + qw) / F_PO"),
    ),
)

MODELS: dict[str, ModelSpec] = {s.name: s for s in (_PG,)}
