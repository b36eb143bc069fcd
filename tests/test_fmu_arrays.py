"""FMI 3.0 array INPUTS through the FMU adapter (issue 5: "map variables by name, scalars and FMI 3.0
array elements (e.g. u[2])"), on the project's blender FMU ``mixer`` (fmus/specs.py, docs/fmus.md).

The mixer has input arrays ``F`` (flows, m3/min) and ``T`` (temperatures, degC) of 3 elements
(FMI 3.0 arrays; FMI 2.0 scalars ``F[1]``..``F[3]``), one state (tank temperature ``Tm``) and the
outputs ``F_out`` = sum F_i, ``T_mix`` = sum F_i T_i / F_out and ``T_out`` = Tm. The reference gains
are the analytic steady-state gains written out in this file:
dT_out/dF_i = (T_i - T_mix) / F_out, dT_out/dT_i = F_i / F_out, dF_out/dF_i = 1, dF_out/dT_i = 0.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from crbridge_fmu import FMUAdapter

import crbridge
from crbridge.adapter import Causality
from crbridge.errors import InputBoundsError, UnknownVariableError

VERSIONS = (2, 3)
FLOWS = ["F[1]", "F[2]", "F[3]"]
TEMPS = ["T[1]", "T[2]", "T[3]"]


@pytest.fixture(scope="module")
def extract_dir(tmp_path_factory: pytest.TempPathFactory) -> str:
    return str(tmp_path_factory.mktemp("mixer-extract"))


@pytest.fixture(params=VERSIONS, ids=lambda v: f"fmi{v}")
def mixer(request: pytest.FixtureRequest, build_project_fmu: Callable[[str, int], Path]) -> Path:
    return build_project_fmu("mixer", request.param)


def nominal_inputs(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Start values of F and T read from the FMU's own XML (FMI 2.0 scalars or FMI 3.0 arrays)."""
    root = ET.fromstring(zipfile.ZipFile(path).read("modelDescription.xml"))
    if root.get("fmiVersion") == "2.0":
        starts = {sv.get("name"): sv[0].get("start") for sv in root.iter("ScalarVariable")}
        return np.array([float(starts[n]) for n in FLOWS]), np.array([float(starts[n]) for n in TEMPS])
    arrays = {v.get("name"): v for v in root.find("ModelVariables")}
    return tuple(np.array([float(s) for s in arrays[n].get("start").split()]) for n in ("F", "T"))


def analytic_gains(F: np.ndarray, T: np.ndarray) -> dict[tuple[str, str], float]:
    """Steady-state gains {(output, input): gain} of the mixer equations (see module docstring)."""
    total = F.sum()
    t_mix = float(F @ T / total)
    out: dict[tuple[str, str], float] = {}
    for i in range(3):
        out["T_out", FLOWS[i]] = (T[i] - t_mix) / total
        out["T_out", TEMPS[i]] = F[i] / total
        out["F_out", FLOWS[i]] = 1.0
        out["F_out", TEMPS[i]] = 0.0
    return out


def test_the_fmus_declare_arrays_in_fmi3_and_scalars_in_fmi2(
    build_project_fmu: Callable[[str, int], Path],
) -> None:
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    for version in VERSIONS:
        path = build_project_fmu("mixer", version)
        assert validate_fmu(str(path)) == []
        names = {v.name: v for v in read_model_description(str(path)).modelVariables}
        if version == 3:
            assert names["F"].shape == (3,)
            assert names["T"].shape == (3,)
            assert names["F"].causality == "input"
            assert not any(n.startswith("F[") for n in names)
        else:
            assert "F" not in names
            assert [names[n].causality for n in FLOWS + TEMPS] == ["input"] * 6


def test_variables_list_the_array_elements_as_inputs(mixer: Path, extract_dir: str) -> None:
    F, T = nominal_inputs(mixer)
    with FMUAdapter().open(mixer, interface="me", extract_dir=extract_dir) as s:
        variables = {v.name: v for v in s.variables()}
        inputs = [v.name for v in s.variables() if v.causality is Causality.INPUT]
        assert inputs == FLOWS + TEMPS
        assert [variables[n].nominal for n in FLOWS] == F.tolist()
        assert [variables[n].nominal for n in TEMPS] == T.tolist()
        assert [variables[n].lower for n in FLOWS] == [0.0] * 3
        assert s.variable("T[3]").causality is Causality.INPUT
        assert variables["Tm"].causality is Causality.STATE


@pytest.mark.parametrize("interface", ["me", "cs"])
def test_setting_one_element_changes_only_that_element(mixer: Path, extract_dir: str, interface: str) -> None:
    F, T = nominal_inputs(mixer)
    with FMUAdapter().open(mixer, interface=interface, extract_dir=extract_dir) as s:
        s.set_values({"F[2]": 1.5, "T[3]": 70.0})
        got = s.get_values(FLOWS + TEMPS)
        F_new, T_new = F.copy(), T.copy()
        F_new[1], T_new[2] = 1.5, 70.0
        assert list(got.values()) == F_new.tolist() + T_new.tolist()
        assert s.solve().converged
        y = s.get_values(["F_out", "T_mix", "T_out"])
        t_mix = F_new @ T_new / F_new.sum()
        assert y["F_out"] == pytest.approx(F_new.sum(), rel=1e-14)
        assert y["T_mix"] == pytest.approx(t_mix, rel=1e-13)
        tol = 1e-10 if interface == "me" else 1e-6  # CS: line-out tolerance
        assert y["T_out"] == pytest.approx(t_mix, rel=tol)
        # set_array: the same path
        s.set_array(["T[1]", "F[1]"], np.array([25.0, 0.75]))
        assert s.get_values(["F[1]", "F[2]", "T[1]", "T[3]"]) == {
            "F[1]": 0.75,
            "F[2]": 1.5,
            "T[1]": 25.0,
            "T[3]": 70.0,
        }


@pytest.mark.parametrize("interface", ["me", "cs"])
def test_study_gains_equal_the_analytic_gains(mixer: Path, interface: str) -> None:
    F, T = nominal_inputs(mixer)
    study: dict[str, Any] = {
        "name": "mixer",
        "model": str(mixer),
        "adapter": "fmu",
        "adapter_options": {"interface": interface},
        "manipulated": [{"name": "F[2]", "allowed_change": 0.1}, {"name": "T[1]", "allowed_change": 5.0}],
        "disturbances": [{"name": "F[3]", "allowed_change": 0.1}, {"name": "T[2]", "allowed_change": 5.0}],
        "controlled": ["T_out", "F_out"],
    }
    r = crbridge.run_study(study)
    expected = analytic_gains(F, T)
    K = r.gains(scaled=False)
    assert list(K.columns) == ["F[2]", "T[1]", "F[3]", "T[2]"]
    assert list(K.index) == ["T_out", "F_out"]
    assert r.nominal_inputs["F[2]"] == F[1]
    if interface == "me":  # exact gains from the directional derivatives
        assert [c.method for c in r.columns] == ["exact"] * 4
        rel, absolute = 1e-9, 1e-12
    else:  # Co-Simulation: perturbation of the line-out only
        assert [c.method for c in r.columns] == ["fd"] * 4
        rel, absolute = 1e-4, 1e-6
    for out in K.index:
        for inp in K.columns:
            assert K.loc[out, inp] == pytest.approx(expected[out, inp], rel=rel, abs=absolute), (out, inp)


def test_unknown_element_and_whole_array_are_clear_errors(mixer: Path, extract_dir: str) -> None:
    with FMUAdapter().open(mixer, interface="me", extract_dir=extract_dir) as s:
        with pytest.raises(UnknownVariableError, match=r"no variable 'F\[4\]'; did you mean") as exc:
            s.set_values({"F[4]": 1.0})
        assert "F[3]" in exc.value.matches
        with pytest.raises(UnknownVariableError, match=r"no variable 'F\[4\]'"):
            s.get_values(["F[4]"])
        # the whole array: crbridge addresses elements one by one, and says so
        for call in (lambda: s.set_values({"F": 1.0}), lambda: s.get_values(["T"]), lambda: s.variable("F")):
            with pytest.raises(UnknownVariableError, match=r"is an array of 3 elements") as exc:
                call()
            assert exc.value.matches[0].endswith("[1]")
            assert len(exc.value.matches) == 3
        # bounds of an element: F >= 0
        with pytest.raises(InputBoundsError, match=r"F\[2\]"):
            s.set_values({"F[2]": -0.1})
        assert s.get_values(["F[2]"])["F[2]"] == nominal_inputs(mixer)[0][1]  # nothing was set


def test_a_study_naming_a_whole_array_fails_before_running(mixer: Path) -> None:
    study = {
        "name": "mixer",
        "model": str(mixer),
        "adapter": "fmu",
        "manipulated": [{"name": "F", "allowed_change": 0.1}],
        "controlled": ["T_out"],
    }
    with pytest.raises(crbridge.errors.CrbridgeError, match=r"'F'.*array of 3 elements"):
        crbridge.run_study(study)
