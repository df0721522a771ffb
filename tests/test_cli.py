"""`workbench run` end to end: outputs, PASS/FAIL, and every bad-input case (exit 2, one message)."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import DATA, PAPER_STUDY, ROOT, run_workbench

BAD_STUDIES = sorted((DATA / "bad_studies").glob("*.toml"))
BAD_CSVS = sorted((DATA / "bad_csv").glob("*.csv"))


_cli = run_workbench


def _expectation(path: Path) -> str:
    first = path.read_text().splitlines()[0]
    assert first.startswith("# expect: "), f"{path} must start with '# expect: <message fragment>'"
    return first[len("# expect: "):]


def _assert_clean_failure(proc, expect, out: Path):
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert expect in lines[0], lines[0]
    assert proc.stdout == ""
    assert not out.exists()
    assert [p.name for p in out.parent.iterdir() if p.name.startswith(".")] == []  # no temp folder left


@pytest.mark.parametrize("study", BAD_STUDIES, ids=[p.stem for p in BAD_STUDIES])
def test_bad_study_file(study, tmp_path):
    out = tmp_path / "out"
    proc = _cli("run", study, "--out", out)
    _assert_clean_failure(proc, _expectation(study), out)
    assert str(study) in proc.stderr  # the message names the file


@pytest.mark.parametrize("csv", BAD_CSVS, ids=[p.stem for p in BAD_CSVS])
def test_bad_csv_input(csv, tmp_path):
    study = tmp_path / "s.toml"
    study.write_text(f'[input]\ncsv = "{csv}"\n[cueing]\n[platform]\ntype = "pneumatic_3dof"\n')
    out = tmp_path / "out"
    proc = _cli("run", study, "--out", out)
    _assert_clean_failure(proc, _expectation(csv), out)
    assert str(csv) in proc.stderr


def test_missing_study_file_and_bad_arguments(tmp_path):
    proc = _cli("run", tmp_path / "nope.toml")
    assert proc.returncode == 2 and "cannot read study file" in proc.stderr and "Traceback" not in proc.stderr
    # argparse's own errors too are one line naming the command (they were usage + error, 2-4 lines)
    for argv, said in ((("run",), "workbench run: the following arguments are required: study"),
                       (("fly", "x"), "workbench: argument command: invalid choice: 'fly'"),
                       (("run", PAPER_STUDY, "--bogus"), "workbench: unrecognized arguments: --bogus"),
                       (("tune", PAPER_STUDY, "--trials", "x"),
                        "workbench tune: argument --trials: invalid int")):
        proc = _cli(*argv)
        assert proc.returncode == 2 and proc.stdout == "", proc
        assert proc.stderr.splitlines() == [proc.stderr.strip()] and said in proc.stderr, proc.stderr


def test_an_output_that_cannot_be_written_is_one_line_and_a_closed_pipe_none():
    """`workbench keys > /dev/full` and `... | head -c 10` ended in tracebacks (OSError,
    BrokenPipeError)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    with open("/dev/full", "w") as full:
        proc = subprocess.run([sys.executable, "-m", "workbench", "keys"], stdout=full,
                              stderr=subprocess.PIPE, text=True, env=env, timeout=120)
    assert proc.returncode == 1
    assert proc.stderr == "workbench: error: cannot write to standard output (No space left on device)\n"
    reader = subprocess.Popen([sys.executable, "-m", "workbench", "keys", "--format", "json-schema"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    reader.stdout.read(10)
    reader.stdout.close()
    assert reader.wait(timeout=120) == 1 and reader.stderr.read() == b""


def _variant(tmp_path: Path, name: str, replacements: dict[str, str]) -> Path:
    text = PAPER_STUDY.read_text()
    for old, new in replacements.items():
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper") / "out"
    proc = _cli("run", PAPER_STUDY, "--out", out)
    return proc, out


def test_default_study_runs_and_passes(paper_run):
    proc, out = paper_run
    assert proc.returncode == 0, proc.stderr
    assert "PASS" in proc.stdout
    report = json.loads((out / "report.json").read_text())
    for name in ("report.md", "report.json", "timeseries.csv", *report["plots"]):
        assert (out / name).stat().st_size > 0, name
    assert {"pose.png", "actuators.png", "cues.png"} <= set(report["plots"])
    assert (report["pass"] is True and report["platform"]["type"] == "pneumatic_3dof"
            and report["cueing"] == "classical")
    assert report["duration_s"] >= 60.0
    assert [a["name"] for a in report["axes"]] == ["A1", "A2", "A3"] and report["axis_kind"] == "actuator"
    for a in report["axes"]:
        assert a["unit"] == "m" and a["limits"]["max_position"] - a["rest"] == pytest.approx(0.1)
        for group in ("peaks", "margin_pct", "violation_s", "first_violation_s"):
            assert set(a[group]) == {"position", "velocity", "acceleration", "jerk"} - (
                {"position"} if group == "peaks" else set()), group
        assert a["first_violation"] is None
        assert min(a["margin_pct"][k] for k in ("position", "velocity", "acceleration")) > 0
    paths = report["code_path"]
    assert set(paths) == {"cueing", "kinematics", "tracking", "perception"}
    assert paths["tracking"] == "ideal (no actuator dynamics)"
    compiled = shutil.which("g++") is not None
    assert all(paths[k].endswith("compiled (step_loop.cpp)") == compiled for k in ("cueing", "kinematics",
                                                                                   "perception")), paths
    assert set(report["fidelity"]) == {"fx", "fy", "fz", "wx", "wy", "wz"}
    assert all("rms_error" in v and "correlation" in v for v in report["fidelity"].values())
    assert "PASS" in (out / "report.md").read_text()
    assert report["realised_dofs"] == ["z", "roll", "pitch"]
    assert "| wz (no yaw on this platform) |" in (out / "report.md").read_text()


def test_timeseries_columns_and_consistency(paper_run):
    _, out = paper_run
    path = out / "timeseries.csv"
    header = path.read_text().splitlines()[0].split(",")
    required = [
        "t_s", "fx_mps2", "fy_mps2", "fz_mps2", "wx_radps", "wy_radps", "wz_radps", "z_cmd_m", "roll_cmd_rad",
        "pitch_cmd_rad", "x_m", "y_m", "yaw_rad",
    ] + [f"l{i}_{u}" for i in (1, 2, 3) for u in ("m", "mps", "mps2")] + [
        "fx_des_mps2", "fx_sim_mps2", "fy_sim_mps2", "fz_sim_mps2",
        "wx_sim_radps", "wy_sim_radps", "wz_sim_radps",
    ]
    for col in required:
        assert col in header, col
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    report = json.loads((out / "report.json").read_text())
    col = {c: data[:, i] for i, c in enumerate(header)}
    rest = report["axes"][0]["rest"]
    assert np.abs(col["l1_m"] - rest).max() == pytest.approx(report["axes"][0]["peak_excursion"], rel=1e-6)
    assert np.abs(col["l2_mps"]).max() == pytest.approx(report["axes"][1]["peaks"]["velocity"], rel=1e-6)


def test_violating_study_fails_and_says_where(tmp_path):
    # Full-scale cues and no tilt limit: 0.7 g braking asks for 44 deg of pitch.
    study = _variant(tmp_path, "violent", {
        "scale = { x = 0.5, y = 0.5, z = 0.5 }\n\n[cueing.angular_velocity]":
            "scale = { x = 1.0, y = 1.0, z = 1.0 }\n\n[cueing.angular_velocity]",
        "max_angle_rad = 0.1396          # 8 deg, smooth limit\n": "",
    })
    out = tmp_path / "out"
    proc = _cli("run", study, "--out", out)
    assert proc.returncode == 1, proc.stderr
    assert "FAIL" in proc.stdout and "exceeded from t =" in proc.stdout
    report = json.loads((out / "report.json").read_text())
    assert report["pass"] is False
    worst = min(report["axes"], key=lambda a: a["margin_pct"]["position"])
    assert worst["margin_pct"]["position"] < 0 and worst["violation_s"]["position"] > 0
    assert worst["first_violation_s"]["position"] is not None
    assert "FAIL" in (out / "report.md").read_text()


def test_calm_study_passes(tmp_path):
    study = _variant(tmp_path, "calm", {
        "scale = { x = 0.5, y = 0.5, z = 0.5 }\n\n[cueing.angular_velocity]":
            "scale = { x = 0.2, y = 0.2, z = 0.2 }\n\n[cueing.angular_velocity]",
    })
    proc = _cli("run", study, "--out", tmp_path / "out")
    assert proc.returncode == 0 and "PASS" in proc.stdout
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["pass"] is True
    assert all(a["margin_pct"]["velocity"] > 50 for a in report["axes"])


def test_rerun_replaces_the_output_folder_whole(tmp_path):
    out = tmp_path / "out"
    study = _variant(tmp_path, "short", {
        'kind = "cruise"\nduration_s = 6.0': 'kind = "cruise"\nduration_s = 1.0',
    })
    assert _cli("run", study, "--out", out).returncode == 0
    assert (out / "cues.png").exists()   # an earlier run's plots go with a rerun that draws none
    assert _cli("run", study, "--out", out, "--no-plots").returncode == 0
    assert not list(out.glob("*.png")) and (out / "report.json").exists()
    assert json.loads((out / ".workbench-output").read_text())["kind"] == "run"


def test_compare_takes_studies_sampled_differently(tmp_path):
    """Two studies on one drive at 100 and 50 Hz: the cue overlay drew every study against the
    first's times and crashed ('x and y must have same first dimension', a traceback)."""
    short = {'kind = "cruise"\nduration_s = 6.0': 'kind = "cruise"\nduration_s = 1.0'}
    fast = _variant(tmp_path, "fast", short)
    slow = _variant(tmp_path, "slow", {**short, 'name = "pneumatic_3dof_paper"': 'name = "slow"',
                                       "sample_rate_hz = 100.0": "sample_rate_hz = 50.0"})
    proc = _cli("compare", fast, slow, "--out", tmp_path / "cmp")
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "cmp" / "cues.png").exists()


def test_default_output_folder_is_results_study_name(tmp_path):
    study = _variant(tmp_path, "short", {'name = "pneumatic_3dof_paper"': 'name = "short_one"'})
    proc = _cli("run", study, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "results" / "short_one" / "report.json").exists()


def test_omct_command_writes_its_table(tmp_path):
    out = tmp_path / "omct"
    proc = _cli("omct", PAPER_STUDY, "--tests", "6", "--out", out)
    assert proc.returncode == 0, proc.stderr
    rows = (out / "omct.csv").read_text().splitlines()
    assert rows[0] == "test,input,output,frequency_radps,gain,phase_deg"
    assert len(rows) == 1 + 12 and all(r.startswith("6,fz,fz,") for r in rows[1:])
    assert (out / "omct.png").stat().st_size > 0 and "Test 6" in (out / "omct.md").read_text()
    bad = _cli("omct", PAPER_STUDY, "--tests", "11", "--out", tmp_path / "x")
    assert bad.returncode == 2 and "numbered 1-10" in bad.stderr and not (tmp_path / "x").exists()


def test_cms_study_runs_end_to_end(tmp_path):
    text = (ROOT / "studies" / "cms_lateral_step.toml").read_text().replace(
        "duration_s = 20.0", "duration_s = 3.0")
    study = tmp_path / "cms_short.toml"
    study.write_text(text)
    out = tmp_path / "out"
    proc = _cli("run", study, "--out", out)
    assert proc.returncode in (0, 1), proc.stderr
    report = json.loads((out / "report.json").read_text())
    assert [j["name"] for j in report["axes"]] == ["A1", "A2", "A3", "A4", "A5", "A6"]
    assert report["axis_kind"] == "joint" and all(j["unit"] == "rad" for j in report["axes"])
    assert report["limits_pass"] == all(j["pass"] for j in report["axes"])
    assert set(report["deviations"]) == {"head.position_error", "head.orientation_error"}
    assert "compiled" in report["code_path"]["ik"] or "Python" in report["code_path"]["ik"]
    header = (out / "timeseries.csv").read_text().splitlines()[0].split(",")
    for col in [
        "t_s", "fx_mps2", "x_cmd_m", "y_cmd_m", "z_cmd_m", "x_m", "y_m", "z_m", "R_m", "alpha_rad",
        "roll_rad", "pitch_rad", "yaw_rad",
    ] + [f"q{i}_{u}" for i in range(1, 7) for u in ("rad", "radps", "radps2")] + [
        "fx_sim_mps2", "wz_sim_radps",
    ]:
        assert col in header, col
    assert "head.position_error" in (out / "report.md").read_text()
    for plot in ("path.png", "joints.png", "cues.png", "pose.png"):
        assert (out / plot).stat().st_size > 0
    data = np.loadtxt(out / "timeseries.csv", delimiter=",", skiprows=1)
    col = {c: data[:, i] for i, c in enumerate(header)}
    assert np.hypot(col["x_m"][0], col["y_m"][0]) == pytest.approx(2.5, abs=1e-9)  # home: R = 2.5 m


def test_no_plots_writes_the_report_without_pngs(tmp_path):
    short = {'kind = "cruise"\nduration_s = 6.0': 'kind = "cruise"\nduration_s = 1.0'}
    study = _variant(tmp_path, "short", short)
    proc = _cli("run", study, "--out", tmp_path / "out", "--no-plots")
    assert proc.returncode == 0, proc.stderr
    assert not list((tmp_path / "out").glob("*.png"))
    assert json.loads((tmp_path / "out" / "report.json").read_text())["plots"] == []
    assert "![" not in (tmp_path / "out" / "report.md").read_text()


def test_omct_jobs_share_the_points_and_give_the_same_table(tmp_path):
    runs = {}
    for jobs in (1, 2):
        proc = _cli("omct", PAPER_STUDY, "--tests", "1", "--jobs", jobs, "--out", tmp_path / f"j{jobs}")
        assert proc.returncode == 0, proc.stderr
        runs[jobs] = (tmp_path / f"j{jobs}" / "omct.csv").read_text()
    assert runs[1] == runs[2] and len(runs[1].splitlines()) == 13
    for jobs in ("0", "100000"):   # as tune's: within this machine's cores and memory
        bad = _cli("omct", PAPER_STUDY, "--jobs", jobs, "--out", tmp_path / "x")
        assert bad.returncode == 2 and "--jobs must be in 1.." in bad.stderr and not (tmp_path / "x").exists()
