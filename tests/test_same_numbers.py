"""Every study in studies/ gives the figures recorded before the one-chain refactor (commit
ee3c43e), to 1e-9 relative: the refactor changed the code's shape, not its numbers. The
recorded figures and the two deliberate differences (jerk convention, dropped fields) are
described in tests/data/golden/README.md."""

import json
import math
import shutil

import pytest
from conftest import DATA, ROBOT_FIGURE_REL, ROBOT_ILL_CONDITIONED, ROBOT_OBJECTIVE_REL, ROOT, robot_study

from workbench.chain import run_study
from workbench.reports.run_report import report_dict
from workbench.study import load_study
from workbench.tuning import load_spec
from workbench.tuning.evaluate import evaluate

GOLDEN = DATA / "golden"
STUDIES = sorted(p.stem for p in GOLDEN.glob("*.json") if not p.stem.startswith("tuning_"))
# The robot's IK amplifies round-off; its figures were recorded with the compiled IK loop.
ROBOT = pytest.mark.skipif(shutil.which("g++") is None,
                           reason="robot figures recorded with the compiled IK loop")


def _flatten(d, prefix=""):
    out = {}
    items = d.items() if isinstance(d, dict) else enumerate(d) if isinstance(d, list) else None
    if items is None:
        return {prefix[:-1]: d}
    for k, v in items:
        out.update(_flatten(v, f"{prefix}{k}."))
    return out


def _figures(report: dict) -> dict:
    flat = _flatten({k: v for k, v in report.items() if k not in ("parameters", "platform")})
    flat["platform"] = report["platform"]["type"]
    pose, z0 = report["pose"], report["pose"]["neutral_position_m"][2]
    z, roll, pitch = pose["commanded"]["z"], pose["commanded"]["roll"], pose["commanded"]["pitch"]
    flat["pose.commanded.peak_heave"] = max(z[1] - z0, z0 - z[0])
    flat["pose.commanded.peak_roll"] = max(abs(roll[0]), abs(roll[1]))
    flat["pose.commanded.peak_pitch"] = max(abs(pitch[0]), abs(pitch[1]))
    return flat


def _same(got, want, rel: float = 1e-9) -> bool:
    if isinstance(want, float) and isinstance(got, (int, float)):
        return math.isclose(got, want, rel_tol=rel, abs_tol=1e-12)
    return got == want


def _compared(name: str, key: str) -> bool:
    """Whether a recorded figure is compared: the robot's ill-conditioned ones are not (conftest)."""
    return not robot_study(name) or not any(part in key for part in ROBOT_ILL_CONDITIONED)


@pytest.mark.parametrize("name", [pytest.param(n, marks=ROBOT) if robot_study(n) else n
                                  for n in STUDIES])
def test_study_reproduces_the_recorded_figures(name):
    """To 1e-9; the robot's to ROBOT_FIGURE_REL, where they hold across machines (conftest)."""
    recorded = json.loads((GOLDEN / f"{name}.json").read_text())["figures"]
    figures = _figures(report_dict(run_study(load_study(ROOT / "studies" / f"{name}.toml"))))
    rel = ROBOT_FIGURE_REL if robot_study(name) else 1e-9
    wrong = {k: (figures.get(k, "missing"), v) for k, v in recorded.items()
             if _compared(name, k) and not _same(figures.get(k), v, rel)}
    assert not wrong, wrong


@pytest.mark.parametrize("name", ["pneumatic_3dof_tune", pytest.param("cms_f1_lap_tune", marks=ROBOT)])
def test_committed_tunings_reevaluate_to_the_recorded_outcome(name):
    """Objectives to 1e-9 (the robot's to ROBOT_OBJECTIVE_REL, conftest); constraints to 1e-8
    absolute (they now hold the limit check's 1e-9 round-off allowance, evaluation/limits.py),
    the robot's each on the side of its limit it was recorded on."""
    recorded = json.loads((GOLDEN / f"tuning_{name}.json").read_text())
    spec = load_spec(ROOT / "studies" / f"{name}.toml")
    for which in ("best", "baseline"):
        want = recorded[which]
        got = evaluate(spec, want["parameters"])
        robot = robot_study(name)
        assert got.objectives == pytest.approx(want["objectives"], rel=ROBOT_OBJECTIVE_REL if robot else 1e-9)
        assert set(got.constraints) >= set(want["constraints"])
        for key, value in want["constraints"].items():
            if robot:
                assert (got.constraints[key] <= 0) == (value <= 0), key
            else:
                assert got.constraints[key] == pytest.approx(value, rel=1e-9, abs=1e-8), key
