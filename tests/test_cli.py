"""The ``crbridge`` command: sub-commands, exit codes, JSON output, one-line errors, Ctrl-C and resume.

demo/run/resume run the real command in subprocesses; the other sub-commands call
:func:`crbridge.cli.main` in-process.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from crbridge import cli

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"
TESTS = Path(__file__).resolve().parent

SLOW_STUDY = """\
name = "slow"
model = "cli_models:SlowLinear"
adapter = "python"
[gains]
method = "fd"
[[manipulated]]
name = "u1"
allowed_change = 1.0
[[manipulated]]
name = "u2"
allowed_change = 2.0
[[disturbances]]
name = "d1"
allowed_change = 1.0
[[disturbances]]
name = "d2"
allowed_change = 1.0
[[controlled]]
name = "y1"
[[controlled]]
name = "y2"
"""


def env(**extra: str) -> dict[str, str]:
    e = dict(os.environ)
    e["PYTHONPATH"] = os.pathsep.join([str(TESTS), e.get("PYTHONPATH", "")]).strip(os.pathsep)
    e.update(extra)
    return e


def crbridge(
    *args: str, cwd: Path | None = None, timeout: float = 120, **extra: str
) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "crbridge", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=env(**extra),
        timeout=timeout,
        check=False,
    )


@pytest.fixture(scope="session")
def demo_run(tmp_path_factory, pg_cstr_fmu2, fmu_cache):
    """One `crbridge demo --json` run in a subprocess, shared by the demo tests."""
    out = tmp_path_factory.mktemp("demo") / "report"
    proc = crbridge("demo", "--out", str(out), "--json", CRBRIDGE_FMU_CACHE=str(fmu_cache))
    return proc, out


# --- in-process sub-commands ---------------------------------------------------------------------
def test_exit_codes_are_documented():
    assert set(cli.EXIT_CODES) == {0, 1, 2, 3, 4, 70, 130}
    doc = (ROOT / "docs" / "cli.md").read_text()
    for code in cli.EXIT_CODES:
        assert f"| {code} |" in doc


def test_validate_ok_and_json(capsys):
    assert cli.main(["validate", str(EXAMPLES / "two_cstr.toml")]) == 0
    assert "valid study 'Two CSTRs in series'" in capsys.readouterr().out
    assert cli.main(["validate", str(EXAMPLES / "lsf_columns.toml"), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["kind"] == "flowsheet"
    assert data["parts"] == ["HPC", "LPC"]


def test_validate_error_is_one_line_with_key_and_line(tmp_path, capsys):
    p = tmp_path / "bad.toml"
    p.write_text(SLOW_STUDY.replace("allowed_change = 2.0", "allowed_change = -2.0"))
    assert cli.main(["validate", str(p)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith("crbridge: error: invalid study file")
    assert "line 11: manipulated[1].allowed_change" in err[0]
    assert "greater than 0" in err[0]
    assert "Traceback" not in err[0]


def test_validate_check_model_finds_misspelt_variables(tmp_path, capsys):
    text = (EXAMPLES / "column.toml").read_text().replace('name = "xB_out"', 'name = "xb_out"')
    p = tmp_path / "col.toml"
    p.write_text(text)
    assert cli.main(["validate", str(p)]) == 0  # the file itself is fine
    capsys.readouterr()
    assert cli.main(["validate", str(p), "--check-model"]) == 2
    err = capsys.readouterr().err
    assert "controlled[1].name = 'xb_out' is not a variable of the model 'column'" in err
    assert "'xB_out'" in err
    assert cli.main(["validate", str(EXAMPLES / "column.toml"), "--check-model", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["model_checked"] is True


def test_several_problems_are_still_one_line(tmp_path, capsys):
    p = tmp_path / "bad.toml"
    text = SLOW_STUDY.replace("allowed_change = 2.0", "allowed_change = -2.0") + "\n[analysis]\nw_mni = 1\n"
    p.write_text(text)
    assert cli.main(["validate", str(p)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "line 11: manipulated[1].allowed_change" in err
    assert " | line 24: analysis.w_mni: unknown key (did you mean 'w_min'?)" in err


def test_usage_errors_exit_2(capsys):
    with pytest.raises(SystemExit) as info:
        cli.main(["run"])
    assert info.value.code == 2
    assert cli.main([]) == 2
    with pytest.raises(SystemExit) as info:
        cli.main(["run", "x.toml", "--jobs", "2", "--dask", "tcp://x:1"])
    assert info.value.code == 2
    capsys.readouterr()


def test_adapters_table_and_json(capsys):
    from crbridge import list_adapters

    assert cli.main(["adapters"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].split()[:3] == ["adapter", "version", "capabilities"]
    names = [ln.split()[0] for ln in out[2:]]
    expected = [a["name"] if isinstance(a, dict) else a.name for a in list_adapters()]
    assert names == expected
    assert {"python", "fmu"} <= set(names)
    assert cli.main(["adapters", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert [d["name"] for d in data] == expected


def test_analyse_linear_model(capsys, cases, tmp_path):
    assert cli.main(["analyse", str(EXAMPLES / "shell_linear.json"), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    exp = cases["shell_process"]["expected"]
    assert data["pairing"] == {"y1": "u1", "y2": "u2"}
    rga = data["rga"]["data"]
    assert rga[0][0] == pytest.approx(exp["rga_ss_11"], abs=0.05)
    tuning = dict(zip(data["tuning"]["index"], data["tuning"]["data"], strict=True))
    kc = data["tuning"]["columns"].index("Kc")
    for loop, ref in exp["imc_pi_lambda_2theta"].items():
        assert tuning[loop][kc] == pytest.approx(ref["Kc"], abs=0.006)
    # text form, and a report directory on request
    out = tmp_path / "rep"
    assert cli.main(["analyse", str(EXAMPLES / "shell_linear.json"), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "pair y1-u1, y2-u2; lambda11 = 1.7" in text
    assert "IMC-PI tuning:" in text
    assert (out / "report.html").is_file()
    assert (out / "dc_map.png").is_file()


def test_analyse_a_cases_block_with_uncontrolled_outputs(tmp_path, capsys, cases):
    c = cases["hen_no_bypass"]
    p = tmp_path / "hen.json"
    p.write_text(json.dumps(c))
    assert cli.main(["analyse", str(p), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["controlled"] == c["controlled"]
    rows = dict(zip(data["uncontrolled"]["index"], data["uncontrolled"]["data"], strict=True))
    assert rows["0 deg"][0] == pytest.approx(c["expected"]["dT3"][0], rel=c["expected"]["tolerance_rel"])
    assert rows["90 deg"][0] == pytest.approx(c["expected"]["dT3"][2], abs=0.01)


def test_analyse_bad_file_exit_2(tmp_path, capsys):
    p = tmp_path / "m.json"
    p.write_text('{"outputs": ["y"], "mvs": ["u"]}')
    assert cli.main(["analyse", str(p)]) == 2
    err = capsys.readouterr().err
    assert "P: expected this key" in err


def test_adapter_errors_exit_3(tmp_path, capsys):
    p = tmp_path / "s.toml"
    p.write_text(SLOW_STUDY.replace('model = "cli_models:SlowLinear"', 'model = "no_such_module:Model"'))
    assert cli.main(["run", str(p), "--out", str(tmp_path / "o"), "--no-progress"]) == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith("crbridge: error:")
    assert "no_such_module" in err[0]


def test_exit_code_mapping():
    from crbridge.errors import (
        AdapterNotFoundError,
        ConvergenceError,
        FMUError,
        SingularGainError,
        StudyFileError,
        UnknownVariableError,
    )

    assert cli.exit_code_for(StudyFileError("x")) == 2
    assert cli.exit_code_for(UnknownVariableError("x")) == 2
    assert cli.exit_code_for(ConvergenceError("x")) == 3
    assert cli.exit_code_for(FMUError("x")) == 3
    assert cli.exit_code_for(AdapterNotFoundError("x")) == 3
    assert cli.exit_code_for(SingularGainError("x")) == 4
    assert cli.exit_code_for(KeyboardInterrupt()) == 130
    assert cli.exit_code_for(RuntimeError("x")) == 70


def test_run_flowsheet_in_process(tmp_path, capsys, cases):
    out = tmp_path / "lsf"
    assert cli.main(["run", str(EXAMPLES / "lsf_columns.toml"), "--out", str(out), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    pairs = [f"{y}-{u}" for y, u in data["pairing"].items()]
    assert pairs == cases["lsf_columns"]["expected"]["pairing"]
    assert all(not s["saturates"] for s in data["saturation"])
    assert Path(data["report"]["html"]).is_file()


# --- subprocesses: demo, run, interrupt and resume ---------------------------------------------------
@pytest.mark.slow
def test_demo_runs_the_fmu_study(demo_run, cases):
    proc, out = demo_run
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert "FMU" in data["demo"]
    assert "using the bundled FMU pg_cstr" in proc.stderr
    # the scaled gain matches the published PG CSTR value (cases.json pg_cstr)
    p = pd.read_csv(out / "gains.csv", index_col=0)
    assert p.loc["T_out", "qw"] / 82.4 == pytest.approx(cases["pg_cstr"]["expected"]["P_gain"], rel=0.01)
    for name in (
        "report.html",
        "dc_map.png",
        "drga.png",
        "dynamics.png",
        "gains.csv",
        "imc_pi_tuning.csv",
        "study.toml",
    ):
        assert (out / name).is_file(), name
    assert (out / "study" / "result.json").is_file()
    assert data["verdicts"][0] == "single loop T_out-qw: no pairing to choose"
    assert any(v.startswith("qw ") for v in data["verdicts"])


@pytest.mark.slow
def test_demo_text_output_says_where_the_report_is(demo_run, fmu_cache):
    _, out = demo_run
    # second run reuses the finished study directory: no re-computation, same report
    proc = crbridge("demo", "--out", str(out), "--no-progress", CRBRIDGE_FMU_CACHE=str(fmu_cache))
    assert proc.returncode == 0, proc.stderr
    assert f"report written to {out / 'report.html'}" in proc.stdout
    assert "resuming the study" in proc.stdout


@pytest.mark.slow
@pytest.mark.parametrize("jobs", ["1", "2"])
def test_ctrl_c_leaves_a_study_directory_that_run_resumes(tmp_path, jobs):
    """Ctrl-C in a terminal sends SIGINT to the whole process group (the CLI and its workers)."""
    study = tmp_path / "slow.toml"
    study.write_text(SLOW_STUDY)
    out = tmp_path / "out"
    log1, log2 = tmp_path / "calls1.log", tmp_path / "calls2.log"
    runs = out / "study" / "runs.jsonl"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "crbridge",
            "run",
            str(study),
            "--out",
            str(out),
            "--no-progress",
            "--jobs",
            jobs,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        env=env(CRB_CALL_LOG=str(log1), CRB_SLOW_SECONDS="0.3"),
    )
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if runs.is_file() and len(runs.read_text().splitlines()) >= 3:
            break
        time.sleep(0.05)
    else:
        proc.kill()
        pytest.fail("the study never logged 3 runs")
    os.killpg(proc.pid, signal.SIGINT)
    _stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "interrupted" in stderr
    assert "resume" in stderr
    assert "Traceback" not in stderr
    done = len(runs.read_text().splitlines())
    assert 3 <= done < 8  # interrupted part-way: 8 runs in all (+ and - for 4 inputs)
    assert not (out / "study" / "result.json").exists()

    resumed = crbridge(
        "run",
        str(study),
        "--out",
        str(out),
        "--no-progress",
        "--json",
        CRB_CALL_LOG=str(log2),
        CRB_SLOW_SECONDS="0.05",
    )
    assert resumed.returncode == 0, resumed.stderr
    assert "resuming the study" in resumed.stderr
    calls = len(log2.read_text().splitlines())
    assert calls <= 8 - done + 2  # only the missing runs (plus the nominal solve) were evaluated
    data = json.loads(resumed.stdout)
    from cli_models import G

    gains = np.array(data["gains"]["data"])
    np.testing.assert_allclose(gains, G[:, :2] * [1.0, 2.0], rtol=1e-6)
    np.testing.assert_allclose(np.array(data["gains_d"]["data"]), G[:, 2:], rtol=1e-6)
    assert len(runs.read_text().splitlines()) == 8


@pytest.mark.slow
def test_run_with_worker_processes_gives_the_same_gains(tmp_path):
    study = tmp_path / "slow.toml"
    study.write_text(SLOW_STUDY)
    proc = crbridge(
        "run",
        str(study),
        "--out",
        str(tmp_path / "o"),
        "--jobs",
        "2",
        "--json",
        "--no-progress",
        CRB_SLOW_SECONDS="0.0",
    )
    assert proc.returncode == 0, proc.stderr
    from cli_models import G

    np.testing.assert_allclose(
        np.array(json.loads(proc.stdout)["gains"]["data"]), G[:, :2] * [1.0, 2.0], rtol=1e-6
    )


def test_failed_runs_give_exit_1_and_a_report_without_them(tmp_path, monkeypatch, capsys):
    monkeypatch.syspath_prepend(str(TESTS))
    monkeypatch.setenv("CRB_SLOW_SECONDS", "0")
    monkeypatch.setenv("CRB_FAIL_INPUT", "d2")
    study = tmp_path / "slow.toml"
    study.write_text(SLOW_STUDY)
    code = cli.main(["run", str(study), "--out", str(tmp_path / "o"), "--json", "--no-progress"])
    captured = capsys.readouterr()
    assert code == 1, captured.err
    data = json.loads(captured.out)
    assert len(data["failed_runs"]) == 1
    assert data["failed_runs"][0].startswith("d2: ")
    assert data["dvs"] == ["d1"]
    assert data["verdicts"][0].startswith("incomplete study: runs failed for d2")
    assert (tmp_path / "o" / "report.html").is_file()


def test_changed_study_in_an_old_directory_is_refused_then_fresh(tmp_path, monkeypatch, capsys):
    monkeypatch.syspath_prepend(str(TESTS))
    monkeypatch.setenv("CRB_SLOW_SECONDS", "0")
    study = tmp_path / "slow.toml"
    study.write_text(SLOW_STUDY)
    out = str(tmp_path / "o")
    assert cli.main(["run", str(study), "--out", out, "--no-progress"]) == 0
    study.write_text(SLOW_STUDY.replace("allowed_change = 2.0", "allowed_change = 3.0"))
    assert cli.main(["run", str(study), "--out", out, "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "holds a different study" in err
    assert "--fresh" in err
    assert cli.main(["run", str(study), "--out", out, "--no-progress", "--fresh", "--json"]) == 0
    gains = np.array(json.loads(capsys.readouterr().out)["gains"]["data"])
    from cli_models import G

    np.testing.assert_allclose(gains, G[:, :2] * [1.0, 3.0], rtol=1e-6)


@pytest.mark.slow
def test_run_on_a_dask_cluster(tmp_path, monkeypatch, capsys):
    distributed = pytest.importorskip("distributed")
    monkeypatch.syspath_prepend(str(TESTS))
    monkeypatch.setenv("CRB_SLOW_SECONDS", "0")
    study = tmp_path / "slow.toml"
    study.write_text(SLOW_STUDY)
    with distributed.LocalCluster(n_workers=1, processes=False, dashboard_address=None) as cluster:
        code = cli.main(
            [
                "run",
                str(study),
                "--out",
                str(tmp_path / "o"),
                "--dask",
                cluster.scheduler_address,
                "--json",
                "--no-progress",
            ]
        )
    captured = capsys.readouterr()
    assert code == 0, captured.err
    from cli_models import G

    np.testing.assert_allclose(
        np.array(json.loads(captured.out)["gains"]["data"]), G[:, :2] * [1.0, 2.0], rtol=1e-6
    )


@pytest.mark.slow
def test_dask_address_that_nobody_answers_is_an_adapter_error(tmp_path, capsys):
    pytest.importorskip("distributed")
    study = tmp_path / "slow.toml"
    study.write_text(SLOW_STUDY)
    code = cli.main(
        ["run", str(study), "--out", str(tmp_path / "o"), "--dask", "tcp://127.0.0.1:9", "--no-progress"]
    )
    assert code == 3
    assert "cannot connect to the Dask scheduler" in capsys.readouterr().err


def test_entry_point_is_installed():
    import shutil

    exe = shutil.which("crbridge", path=str(Path(sys.executable).parent))
    assert exe is not None
    proc = subprocess.run([exe, "--version"], capture_output=True, text=True, check=False, timeout=60)
    assert proc.returncode == 0
    assert proc.stdout.startswith("crbridge ")
