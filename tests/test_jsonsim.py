"""The worked third-party adapter (examples/crbridge-jsonsim): a simulator in a real subprocess.

Needs ``pip install -e examples/crbridge-jsonsim`` (CI does it); the adapter is then found through
its own entry point, exactly like any third-party plug-in.
"""

from __future__ import annotations

import json
import pickle
import sys
import textwrap
from importlib.metadata import entry_points

import numpy as np
import pytest
from crbridge_jsonsim import JsonSimAdapter, case_path
from crbridge_python.adapter import PythonAdapter

import crbridge
from crbridge.errors import (
    AdapterError,
    InputBoundsError,
    SimulatorCrashedError,
    SimulatorTimeoutError,
    UnknownVariableError,
    ValidationError,
)
from crbridge.holdups import VesselHoldup
from crbridge.plugins import refresh_adapters, reopen


@pytest.fixture(autouse=True)
def known_adapters(monkeypatch):
    """Only the adapters this file uses are imported by discovery."""
    monkeypatch.setenv("CRBRIDGE_ADAPTERS", "python,jsonsim")
    refresh_adapters()
    yield
    monkeypatch.delenv("CRBRIDGE_ADAPTERS")
    refresh_adapters()


@pytest.fixture(scope="module")
def pg():
    with JsonSimAdapter().open(case_path("pg_cstr")) as s:
        yield s


def test_registered_through_its_own_entry_point():
    eps = {e.name: e for e in entry_points(group="crbridge.adapters")}
    assert eps["jsonsim"].value == "crbridge_jsonsim.adapter:JsonSimAdapter"
    assert eps["jsonsim"].dist.name == "crbridge-jsonsim"
    rows = {r["name"]: r for r in crbridge.list_adapters()}
    assert rows["jsonsim"]["status"] == "ok"
    assert rows["jsonsim"]["capabilities"]["holdups"] is True
    assert rows["jsonsim"]["capabilities"]["jacobian"] is False


def test_open_model_chooses_jsonsim_by_suffix_and_runs_a_real_subprocess():
    with crbridge.open_model(case_path("blender")) as s:
        assert s.adapter.name == "jsonsim"
        assert s.process.pid > 0
        assert s.process.poll() is None
        info = s.solve()
        assert info.converged
        assert s.get_values(["Fc", "Tco"]) == {"Fc": 100.0, "Tco": 23.0}
        proc = s.process
    assert proc.poll() is not None  # closed with the session


def test_same_answers_as_the_in_process_model(pg):
    with PythonAdapter().open("pg_cstr") as ref:
        for qw in (5.325, 6.0, 4.0):
            pg.set_values({"qw": qw})
            ref.set_values({"qw": qw})
            info = pg.solve()
            ref.solve()
            assert info.converged
            assert info.residual_norm < 1e-9
            names = ["T_out", "C_out", "conversion"]
            assert pg.get_values(names) == pytest.approx(ref.get_values(names), rel=1e-10)
    pg.set_values({"qw": 5.325})
    pg.solve()


def test_variables_holdups_snapshot(pg):
    vs = {v.name: v for v in pg.variables()}
    assert vs["qw"].unit == "m3/h"
    assert vs["qw"].upper == 10.65
    assert vs["T"].causality.value == "state"
    assert vs["C"].upper == np.inf
    h = pg.holdups()["reactor"]
    assert isinstance(h, VesselHoldup)
    assert h.volume_m3 == pytest.approx(1.135)
    snap = pg.snapshot()
    t0 = pg.get_values(["T"])["T"]
    pg.set_values({"qw": 7.0})
    pg.solve()
    assert pg.get_values(["T"])["T"] != pytest.approx(t0)
    pg.restore(snap)
    assert pg.get_values(["T", "qw"]) == {"T": t0, "qw": 5.325}
    assert pickle.loads(pickle.dumps(snap)) == snap


def test_reported_errors_become_crbridge_errors(pg):
    with pytest.raises(UnknownVariableError, match="did you mean 'T_out'") as err:
        pg.get_values(["Tout"])
    assert err.value.variable == "Tout"
    assert err.value.adapter == "jsonsim"
    with pytest.raises(InputBoundsError, match=r"'qw' = 100\.0 m3/h is outside") as err:
        pg.set_values({"qw": 100.0})
    assert err.value.variable == "qw"
    assert pg.sim.alive  # an error reply keeps the simulator running
    assert pg.get_values(["qw"])["qw"] == 5.325


def test_process_that_dies_is_a_simulator_crashed_error():
    with JsonSimAdapter().open(case_path("pg_cstr")) as s:
        assert s.solve().converged
        s.process.kill()  # the simulator dies (segfault, licence loss, OOM killer...)
        s.process.wait()
        with pytest.raises(SimulatorCrashedError, match=r"simulator process \d+ \(jsonsim\)") as err:
            s.solve()
        assert err.value.returncode is not None
        with pytest.raises(SimulatorCrashedError, match="is not running"):
            s.get_values(["T"])


def test_process_that_dies_at_startup_reports_its_stderr():
    script = "import sys; sys.stderr.write('licence server not reachable\\n'); sys.exit(3)"
    with pytest.raises(SimulatorCrashedError, match=r"(?s)exit code 3.*licence server not reachable") as err:
        JsonSimAdapter().open(case_path("pg_cstr"), command=[sys.executable, "-c", script])
    assert err.value.returncode == 3
    assert err.value.call == "startup"


def test_process_that_dies_mid_request(tmp_path):
    script = tmp_path / "dies.py"
    script.write_text(
        textwrap.dedent(
            """
            import json, os, sys
            print(json.dumps({"hello": "jsonsim", "protocol": 1, "model": "x"}), flush=True)
            sys.stdin.readline()
            sys.stderr.write("segmentation fault in solver\\n"); sys.stderr.flush()
            os._exit(139)
            """
        )
    )
    with JsonSimAdapter().open(case_path("pg_cstr"), command=[sys.executable, str(script)]) as s:
        with pytest.raises(
            SimulatorCrashedError, match=r"(?s)died during 'solve': exit code 139.*segmentation"
        ) as err:
            s.solve()
        assert err.value.returncode == 139


def test_timeout_stops_the_process():
    with JsonSimAdapter().open(case_path("pg_cstr"), solve_delay=5.0, solve_grace=0.2) as s:
        with pytest.raises(SimulatorTimeoutError, match=r"did not answer 'solve' within 0\.5 s") as err:
            s.solve(timeout=0.3)
        assert err.value.timeout == pytest.approx(0.5)
        assert not s.sim.alive
        with pytest.raises(SimulatorCrashedError, match="exceeded its timeout"):
            s.get_values(["T"])


@pytest.mark.parametrize(
    ("reply", "match"),
    [
        ("this is not json", "expected one JSON object per line, got 'this is not json'"),
        (json.dumps({"id": 999, "ok": True, "result": None}), "does not answer request 1"),
    ],
)
def test_protocol_errors(tmp_path, reply, match):
    script = tmp_path / "bad.py"
    script.write_text(
        textwrap.dedent(
            f"""
            import json, sys
            print(json.dumps({{"hello": "jsonsim", "protocol": 1, "model": "x"}}), flush=True)
            sys.stdin.readline()
            print({reply!r}, flush=True)
            sys.stdin.readline()
            """
        )
    )
    with JsonSimAdapter().open(case_path("pg_cstr"), command=[sys.executable, str(script)]) as s:
        with pytest.raises(AdapterError, match=match):
            s.get_values(["T"])
        assert not s.sim.alive


def test_wrong_greeting_or_protocol_version(tmp_path):
    for hello, match in (
        ("hi there", "did not greet"),
        ('{"hello": "jsonsim", "protocol": 7}', "protocol 7"),
    ):
        script = tmp_path / "greet.py"
        script.write_text(f"print({hello!r}, flush=True)\nimport sys\nsys.stdin.readline()\n")
        with pytest.raises(AdapterError, match=match):
            JsonSimAdapter().open(case_path("pg_cstr"), command=[sys.executable, str(script)])


def test_bad_options_and_missing_case(tmp_path):
    with pytest.raises(ValidationError, match="did you mean 'call_timeout'"):
        JsonSimAdapter().open(case_path("pg_cstr"), call_timout=3)
    with pytest.raises(ValidationError, match="positive number of seconds"):
        JsonSimAdapter().open(case_path("pg_cstr"), call_timeout=0)
    with pytest.raises(ValidationError, match="does not exist"):
        JsonSimAdapter().open(tmp_path / "missing.jsonsim")
    with pytest.raises(ValidationError, match="known cases"):
        case_path("nope")
    bad = tmp_path / "bad.jsonsim"
    bad.write_text('{"model": "no_such_model_xyz"}')
    with pytest.raises(SimulatorCrashedError, match="cannot load case"):
        JsonSimAdapter().open(bad)


def test_reopen_spec_starts_a_new_process_in_the_same_state():
    with JsonSimAdapter().open(case_path("pg_cstr")) as s:
        s.set_values({"qw": 6.0})
        s.solve()
        spec = pickle.loads(pickle.dumps(s.reopen_spec()))
        t = s.get_values(["T"])["T"]
        pid = s.process.pid
    with reopen(spec) as s2:
        assert s2.process.pid != pid
        assert s2.get_values(["qw", "T"]) == {"qw": 6.0, "T": t}
        assert s2.solve().method == "warm-start"


def test_perturbation_study_through_the_external_simulator():
    study = {
        "name": "pg_cstr via jsonsim",
        "model": str(case_path("pg_cstr")),
        "adapter": "jsonsim",
        "manipulated": [{"name": "qw"}],
        "disturbances": [{"name": "F_PO", "allowed_change": 9.356}, {"name": "T0", "allowed_change": 5.0}],
        "controlled": [{"name": "T_out", "span": "nominal"}],
        "gains": {"method": "fd"},
    }
    result = crbridge.run_study(study)
    reference = crbridge.run_study({**study, "model": "pg_cstr", "adapter": "python"})
    np.testing.assert_allclose(result.P_scaled.to_numpy(), reference.P_scaled.to_numpy(), rtol=1e-9)
    np.testing.assert_allclose(result.Pd_scaled.to_numpy(), reference.Pd_scaled.to_numpy(), rtol=1e-9)
    # published fully scaled gain of the PG CSTR (METHODS.md section 9 case 4)
    assert result.P_fully_scaled.loc["T_out", "qw"] == pytest.approx(-0.552, abs=0.002)
    assert "reactor" in result.holdups


def test_session_capabilities_follow_the_simulated_case(pg):
    assert pg.capabilities.holdups
    assert not pg.capabilities.jacobian
    with JsonSimAdapter().open(case_path("blender")) as s:
        assert not s.capabilities.holdups  # the blender reports no holdup data
        assert s.capabilities.snapshot


def test_an_unclosed_session_stops_its_process_when_collected():
    import gc
    import os
    import time

    s = JsonSimAdapter().open(case_path("pg_cstr"))
    proc = s.process
    del s
    gc.collect()
    deadline = time.monotonic() + 5
    while proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert proc.poll() is not None
    with pytest.raises(ProcessLookupError):
        os.kill(proc.pid, 0)  # reaped, not a zombie
