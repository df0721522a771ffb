"""Bad values that a fuzzing of the commands found crashing (a traceback) or passing unsaid: each
is now one message naming the file and the key, exit 2, and nothing written or deleted."""

import importlib.util
import json
import socket
import tomllib

import pytest
import tomli_w
from conftest import ROOT, run_workbench

from workbench import cli

STEP = {"sample_rate_hz": 100.0, "step": {"duration_s": 2.0, "specific_force_mps2": [1.0, 2.0, 9.81]}}


def _study(tmp_path, shipped: str, change, name: str = "study.toml"):
    """``studies/<shipped>.toml`` on a 2 s step input, ``change(document)`` applied, in tmp_path."""
    doc = tomllib.loads((ROOT / "studies" / f"{shipped}.toml").read_text())
    doc["input"] = dict(STEP)
    change(doc)
    path = tmp_path / name
    path.write_text(tomli_w.dumps(doc))
    return path


def _refused(argv, capsys, *fragments) -> str:
    assert cli.main([str(a) for a in argv]) == 2
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    for fragment in fragments:
        assert fragment in err, err
    return err


def _set(**values):
    """A change of the document: each key path ("a__b" for a.b) set to its value."""
    def change(doc):
        for path, value in values.items():
            *tables, key = path.split("__")
            node = doc
            for table in tables:
                node = node.setdefault(table, {})
            node[key] = value
    return change


def _drive(*maneuvers):
    """A change of the document: its input a drive of ``maneuvers`` at 100 Hz."""
    def change(doc):
        drive = {"initial_speed_mps": 20.0, "maneuvers": list(maneuvers)}
        doc["input"] = {"sample_rate_hz": 100.0, "drive": drive}
    return change


@pytest.mark.parametrize("shipped,change,fragment", [
    ("pneumatic_3dof_paper", _set(cueing__algorithm=["classical"]),
     "cueing.algorithm: unknown algorithm ['classical']"),
    ("pneumatic_3dof_paper", _set(platform__type={"a": 1}), "platform.type: expected one of"),
    ("pneumatic_3dof_tracked", _set(limits__velocity_mps=1e-12, tracking__park_m=0.7),
     "tracking: Ruckig cannot plan the rest-to-rest move"),
    ("pneumatic_3dof_tracked", _set(tracking__servo__time_constant_s=1e-12),
     "time_constant_s = 1e-12 makes a lag faster than 1e-06 s, which is no lag"),
    ("pneumatic_3dof_paper",   # was PASS, legs of 1e8 m
     _set(platform__platform_joints_m=[[1e8, 0, 0], [-0.5, 0.15, 0], [-0.5, -0.15, 0]]),
     "platform: platform_joints_m: joint 1 is 1e+08 m out, beyond 20 m"),
    ("hexapod_hobby", _set(platform__neutral_height_m=900.0), "neutral_height_m: 900 m is beyond 20 m"),
    ("pneumatic_3dof_paper",   # a bump of two samples, zero at both: it vanished and the run passed
     _drive({"kind": "cruise", "duration_s": 1.0}, {"kind": "bump", "duration_s": 0.02, "peak_mps2": 5.0},
            {"kind": "cruise", "duration_s": 1.0}),
     "input.drive: maneuvers[1] (bump): 0.02 s is fewer than 4 samples 0.01 s apart, too short to show"),
    ("pneumatic_3dof_tracked", _set(tracking__preview_s=1e6),   # ran, legs still: a FAIL, exit 1
     "tracking.preview_s: 1e+06 s is longer than the input (2 s): the legs would aim past its end"),
    ("pneumatic_3dof_mpc", _set(cueing__horizon_s=0.005, cueing__step_s=0.005),   # ran and passed
     "cueing: step_s: 0.005 s is shorter than the 0.01 s sample period (its stages are whole samples)"),
    ("pneumatic_3dof_mpc", _set(cueing__horizon_s=1e6),
     "cueing: horizon_s: 1e+06 s in steps of 0.2 s is 5e+06 stages"),
    ("cms_f1_lap", _set(platform__ik__period_s=10.0),
     "period_s: 10 s is longer than 0.1 s: an IK loop that slow controls nothing"),
    ("cms_lateral_step", _set(platform__ik__period_s=1.0),   # ran on 4 samples of a 3 s input, unsaid
     "period_s: 1 s is longer than 0.1 s: an IK loop that slow controls nothing"),
    ("pneumatic_3dof_paper",   # its ramp_s was ignored without a word
     _drive({"kind": "cruise", "duration_s": 1.0},
            {"kind": "bump", "duration_s": 0.5, "peak_mps2": 3.0, "ramp_s": 0.2}),
     "maneuvers[1]: maneuver ramp_s: a bump has no ramp"),
    ("cms_lateral_step", _set(cueing__start_radius_m=1e6),   # a head 1000 km out was taken as asked
     "cueing: start_radius_m: 1e+06 m is outside [0, 20] m"),
    ("cms_lateral_step", _set(cueing__start_height_m=-50.0),
     "cueing: start_height_m: -50 m is outside [-20, 20] m"),
])
def test_a_bad_value_is_one_message_naming_the_key(tmp_path, capsys, shipped, change, fragment):
    study = _study(tmp_path, shipped, change)
    _refused(["run", study, "--out", tmp_path / "out", "--no-plots"], capsys, str(study), fragment)
    assert not (tmp_path / "out").exists()


def _csv(path, header="t_s,fx_mps2,fy_mps2,fz_mps2,wx_radps,wy_radps,wz_radps", cell="0"):
    rows = [header] + [f"{0.01 * k:g},{cell if k == 2 else 0},0,9.81,0,0,0" for k in range(5)]
    path.write_text("\n".join(rows) + "\n")
    return path


def test_bad_input_files_are_named_as_what_they_are(tmp_path, capsys):
    (tmp_path / "folder.csv").mkdir()
    study = _study(tmp_path, "pneumatic_3dof_paper", lambda d: d.update(input={"csv": "folder.csv"}))
    _refused(["run", study, "--out", tmp_path / "out"], capsys, "input.csv: not a file")
    _csv(tmp_path / "twice.csv", header="t_s,fx_mps2,fy_mps2,fz_mps2,wx_radps,wy_radps,wz_radps,fx_mps2")
    study = _study(tmp_path, "pneumatic_3dof_paper", lambda d: d.update(input={"csv": "twice.csv"}))
    _refused(["run", study, "--out", tmp_path / "out"], capsys,
             "twice.csv line 1: column(s) fx_mps2 more than once")
    _csv(tmp_path / "long.csv", cell="9" * 100_000 + "e999")
    study = _study(tmp_path, "pneumatic_3dof_paper", lambda d: d.update(input={"csv": "long.csv"}))
    err = _refused(["run", study, "--out", tmp_path / "out"], capsys, "(100004 characters)")
    assert len(err) < 300
    telemetry = {"file": "t.csv", "time_column": "t", "columns": {"fx": "ax", "fy": ""}}
    (tmp_path / "t.csv").write_text("t,ax,ay\n0,0,0\n0.01,0,0\n0.02,0,0\n")
    study = _study(tmp_path, "pneumatic_3dof_paper", lambda d: d.update(input={"telemetry": telemetry}))
    _refused(["run", study, "--out", tmp_path / "out"], capsys, "columns: fy: expected a column name")
    telemetry = {**telemetry, "columns": {"fx": "ax", "fy": "ay"}, "gravity_mps2": 0.0}
    study = _study(tmp_path, "pneumatic_3dof_paper", lambda d: d.update(input={"telemetry": telemetry}))
    _refused(["run", study, "--out", tmp_path / "out"], capsys,
             "input.telemetry: gravity_mps2: 0 m/s^2 is outside")
    assert not (tmp_path / "out").exists()


def test_a_file_sample_rate_that_leaves_too_short_an_input_is_named(tmp_path, capsys):
    """A logger file without a time column lasts what input.telemetry.file_sample_rate_hz makes of
    its rows: at 1 GHz, 300 rows are too short for the study's 100 Hz, and that rate is named."""
    (tmp_path / "t.csv").write_text("ax,ay\n" + "0,0\n" * 300)
    telemetry = {"file": "t.csv", "file_sample_rate_hz": 1e9, "columns": {"fx": "ax", "fy": "ay"}}
    study = _study(tmp_path, "pneumatic_3dof_paper",
                   lambda d: d.update(input={"telemetry": telemetry, "sample_rate_hz": 100.0}))
    _refused(["run", study, "--out", tmp_path / "out"], capsys, "input.sample_rate_hz: 100 Hz gives fewer",
             "(300 rows of", "t.csv at input.telemetry.file_sample_rate_hz = 1e+09 Hz)")


def test_a_logger_file_at_its_own_rate_is_still_held_to_the_memory_budget(tmp_path, capsys, monkeypatch):
    """Without input.sample_rate_hz the file runs at file_sample_rate_hz, and its samples must
    still fit this machine's memory (the file is named)."""
    from workbench import budget

    monkeypatch.setattr(budget, "available_memory_bytes", lambda: 1e5)
    (tmp_path / "t.csv").write_text("ax,ay\n" + "0,0\n" * 300)
    telemetry = {"file": "t.csv", "file_sample_rate_hz": 100.0, "columns": {"fx": "ax", "fy": "ay"}}
    study = _study(tmp_path, "pneumatic_3dof_paper", lambda d: d.update(input={"telemetry": telemetry}))
    _refused(["run", study, "--out", tmp_path / "out"], capsys, "t.csv: 2.99 s every 0.01 s is 300 samples",
             "run a shorter part of it")


def test_inputs_faster_than_any_platform_or_logger_are_refused(tmp_path, capsys):
    """Times in another unit than seconds (here 1e-15 s apart) used to run at 1e15 Hz and PASS
    over 3e-13 s (and 1e7 s apart into 'the command is not finite'). Outside 1 Hz .. 100 kHz a
    file at its own rate, a logger file's rate and the study's rate are refused, each named."""
    rows = "".join(f"{k * 1e-15!r},0.1,0,9.81,0,0,0\n" for k in range(300))
    (tmp_path / "m.csv").write_text("t_s,fx_mps2,fy_mps2,fz_mps2,wx_radps,wy_radps,wz_radps\n" + rows)
    study = _study(tmp_path, "pneumatic_3dof_paper", lambda d: d.update(input={"csv": "m.csv"}))
    _refused(["run", study, "--out", tmp_path / "out"], capsys, "m.csv: samples 1e-15 s apart, 1e+15 Hz: "
             "outside 1 Hz .. 100 kHz; are its times in seconds?")
    (tmp_path / "t.csv").write_text("ax,ay\n" + "0,0\n" * 300)
    telemetry = {"file": "t.csv", "file_sample_rate_hz": 1e6, "columns": {"fx": "ax", "fy": "ay"}}
    study = _study(tmp_path, "pneumatic_3dof_paper", lambda d: d.update(input={"telemetry": telemetry}))
    _refused(["run", study, "--out", tmp_path / "out"], capsys, "1e+06 Hz (300 rows of",
             "t.csv at input.telemetry.file_sample_rate_hz = 1e+06 Hz): outside 1 Hz .. 100 kHz")
    study = _study(tmp_path, "pneumatic_3dof_paper", _set(input__sample_rate_hz=2e5))
    _refused(["run", study, "--out", tmp_path / "out"], capsys,
             "input: sample_rate_hz: 200000 Hz is outside 1 Hz .. 100 kHz")
    rows = "".join(f"{k * 1e7!r},0.1,0,9.81,0,0,0\n" for k in range(3))   # ran into 'not finite'
    (tmp_path / "m.csv").write_text("t_s,fx_mps2,fy_mps2,fz_mps2,wx_radps,wy_radps,wz_radps\n" + rows)
    study = _study(tmp_path, "pneumatic_3dof_paper", lambda d: d.update(input={"csv": "m.csv"}))
    _refused(["run", study, "--out", tmp_path / "out"], capsys, "m.csv: samples 1e+07 s apart, 1e-07 Hz")
    (tmp_path / "m.csv").write_text("t_s,fx_mps2,fy_mps2,fz_mps2,wx_radps,wy_radps,wz_radps\n"
                                    "0,0.1,0,9.81,0,0,0\n0.01,0.1,0,9.81,0,0,0\n")   # ran: PASS over 0.01 s
    study = _study(tmp_path, "pneumatic_3dof_paper", lambda d: d.update(input={"csv": "m.csv"}))
    _refused(["run", study, "--out", tmp_path / "out"], capsys, "m.csv: 2 samples; a run needs at least 3")
    assert not (tmp_path / "out").exists()
    short = {"sample_rate_hz": 1e5, "step": {**STEP["step"], "duration_s": 0.01}}
    ok = _study(tmp_path, "pneumatic_3dof_paper", lambda d: d.update(input=short))
    assert cli.main(["run", str(ok), "--out", str(tmp_path / "out"), "--no-plots"]) == 0   # the bound runs


def test_filters_too_fast_for_the_period_are_named_and_stiff_sensors_run(tmp_path, capsys):
    """A washout filter with zeta 1e5 (or omega 1e8) gave 'the cueing algorithm's command is not
    finite', naming no parameter: its step's matrix exponential does not hold beyond |A| dt = 64.
    A perception time constant of 1e-9 s (a numeric discretisation, which now takes more
    squarings) gave a NaN report and a traceback; it runs, perceiving as with 1e-6 s."""
    study = _study(tmp_path, "pneumatic_3dof_paper", _set(cueing__translational__x__zeta=1e5))
    _refused(["run", study, "--out", tmp_path / "out"], capsys,
             "cueing.translational.x (zeta 100000, omega_n_radps 2.5, omega_b_radps 1): too fast for the "
             "0.01 s period (|A| period = 1e+04, above 64")
    perceived = []
    for t_s in (1e-9, 1e-6):
        stiff = _study(tmp_path, "pneumatic_3dof_paper", _set(perception__canal__x__t_s_s=t_s), "stiff.toml")
        assert cli.main(["run", str(stiff), "--out", str(tmp_path / "out"), "--no-plots", "--force"]) == 0
        report = json.loads((tmp_path / "out" / "report.json").read_text())
        perceived.append(report["perception"]["axes"]["wx"]["rms_error"])
    assert perceived[0] == pytest.approx(perceived[1], rel=1e-4)


def test_a_tuning_that_cannot_search_or_repair_is_refused(tmp_path, capsys):
    """Every objective weight 0 ran a tuning whose every trial scored 0 ('best feasible trial 0:
    objective 0'); --repair with a --storage database was ignored without a word."""
    def all_zero(doc):
        doc["tune"]["objective"] = [{"metric": "fidelity.rms_error", "weights": {"fx": 0.0, "wy": 0.0}}]
    study = _study(tmp_path, "pneumatic_3dof_tune", all_zero)
    _refused(["tune", study, "--trials", 1, "--out", tmp_path / "out"], capsys,
             "tune.objective[0].weights: at least one weight must be positive")
    study = _study(tmp_path, "pneumatic_3dof_tune", lambda d: None, "fine.toml")
    storage = f"sqlite:///{tmp_path / 'x.db'}"
    _refused(["tune", study, "--repair", "--storage", storage, "--out", tmp_path / "out"], capsys,
             "--repair mends the journal file tune.log; a --storage database has none to mend")
    assert not (tmp_path / "out").exists() and not (tmp_path / "x.db").exists()


def test_a_tuning_refuses_its_seed_and_inputs_before_its_first_trial(tmp_path, capsys):
    seed = _study(tmp_path, "pneumatic_3dof_tune", _set(tune__seed=-1), "seed.toml")
    _refused(["tune", seed, "--trials", 1, "--out", tmp_path / "out"], capsys,
             "tune.seed: expected an integer from 0 to 2**32 - 1, got -1")
    _csv(tmp_path / "text.csv", cell="fast")

    def bad_second_input(doc):
        doc["tune"]["input"] = [dict(STEP), {"csv": "text.csv", "validation": True}]
    inputs = _study(tmp_path, "pneumatic_3dof_tune", bad_second_input, "inputs.toml")
    _refused(["tune", inputs, "--trials", 1, "--out", tmp_path / "out"], capsys,
             f"{inputs}: tune.input[1]: {tmp_path / 'text.csv'} line 4: column fx_mps2: not a number "
             "('fast')")
    assert not (tmp_path / "out").exists()


def test_force_never_replaces_the_folder_that_holds_the_study(tmp_path, capsys):
    folder = tmp_path / "mine"
    folder.mkdir()
    study = _study(folder, "pneumatic_3dof_paper", lambda d: None)
    for out in (folder, tmp_path):
        _refused(["run", study, "--out", out, "--force", "--no-plots"], capsys,
                 f"{out}: holds {study}, which this command reads")
    assert study.is_file()


def test_a_storage_proxy_on_a_port_in_use_is_one_message(tmp_path):
    """The command's whole stderr (a subprocess: gRPC would log to the process' own) is the one
    error: no announcement of a proxy that never listened, no gRPC log line."""
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        out = run_workbench("storage-proxy", "--storage", f"sqlite:///{tmp_path / 'x.db'}", "--host",
                            "127.0.0.1", "--port", port, cwd=tmp_path)
    assert out.returncode == 2 and out.stdout == ""
    assert out.stderr.splitlines() == [
        f"workbench: error: storage-proxy: --host 127.0.0.1 --port {port}: cannot listen there (Address "
        "already in use: a port in use, or an address this machine does not have?)"]


def test_a_storage_proxy_without_grpc_and_a_storage_without_its_driver_are_one_message(tmp_path, capsys,
                                                                                      monkeypatch):
    """Without grpcio the proxy used to announce itself and then print a traceback; without the
    URL's driver Optuna's message named no module."""
    from workbench.tuning import storage

    with monkeypatch.context() as m:
        m.setattr(storage, "_installed", lambda module: module != "grpc")
        _refused(["storage-proxy", "--storage", f"sqlite:///{tmp_path / 'x.db'}"], capsys,
                 "storage-proxy: Optuna's gRPC server needs grpcio and protobuf (python3 -m pip install "
                 "grpcio protobuf)")
    if importlib.util.find_spec("pg8000") is None:
        study = _study(tmp_path, "pneumatic_3dof_tune", lambda d: None)
        err = _refused(["tune", study, "--storage", "postgresql+pg8000://me:hidden@127.0.0.1:1/db", "--out",
                        tmp_path / "out"], capsys, "its database driver 'pg8000' is not installed",
                       "python3 -m pip install 'psycopg[binary]'")
        assert "hidden" not in err and not (tmp_path / "out").exists()


def test_a_short_password_is_hidden_without_mangling_the_message():
    from workbench.tuning.storage import _storage_error

    said = str(_storage_error("postgresql://me:p@db.example/tuning", RuntimeError(
        "connection to db.example, port 5432 failed: password p rejected")))
    assert said == ("--storage postgresql://me:***@db.example/tuning: connection to db.example, port 5432 "
                    "failed: password *** rejected")


@pytest.mark.parametrize("argv", [["run", "STUDY", "--out", ""], ["omct", "STUDY", "--tests", ""]])
def test_an_empty_flag_value_is_refused_not_taken_as_the_default(tmp_path, capsys, monkeypatch, argv):
    monkeypatch.chdir(tmp_path)
    study = _study(tmp_path, "pneumatic_3dof_paper", lambda d: None)
    flag = argv[2]
    _refused([study if a == "STUDY" else a for a in argv], capsys, f"{flag}: empty; give a value")
    assert not (tmp_path / "results").exists()
