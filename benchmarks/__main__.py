"""`python -m benchmarks [--quick]`: throughput of the chains against per-sample baselines.

Prints a table and writes benchmarks/results.json: a list of rows with chain, samples_per_s,
baseline_samples_per_s, speedup, peak_memory_mb (and a note). Times are the best of a few
repetitions on one core (the tuning rows run one and two worker processes).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
import ruckig

from benchmarks.baseline import run_chain
from workbench.evaluation.limits import check_limits
from workbench.study import load_study
from workbench.tracking import AxisLimits, RuckigTracker

ROOT = Path(__file__).resolve().parents[1]


def _best_time(fn, repeat=3):
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _peak_mb(fn) -> float:
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 1e6


def _row(chain, samples, seconds, baseline_samples, baseline_seconds, memory_mb, note=""):
    sps = samples / seconds
    base = baseline_samples / baseline_seconds if baseline_seconds else None  # None: no baseline
    return {"chain": chain, "samples_per_s": sps, "baseline_samples_per_s": base,
            "speedup": sps / base if base else None, "peak_memory_mb": memory_mb, "note": note}


def bench_3dof(rate_hz: float, baseline_samples: int) -> dict:
    study = load_study(ROOT / "studies" / "pneumatic_3dof_paper.toml")
    study = dataclasses.replace(study, input=dataclasses.replace(study.input, sample_rate_hz=rate_hz))
    signal = study.load_signal()
    cueing, platform = study.make_cueing(), study.make_platform()

    def chain():
        traj = platform.realise(cueing.run(signal).motion)
        check_limits(traj.t_s, platform.actuator_names, platform.rest_actuator_m, traj.actuator_m,
                     traj.actuator_mps, traj.actuator_mps2, study.limits)

    seconds = _best_time(chain)
    short = type(signal)(signal.t_s[:baseline_samples], signal.specific_force_mps2[:baseline_samples],
                         signal.angular_velocity_radps[:baseline_samples])
    base_seconds = _best_time(lambda: run_chain(study.cueing, platform, short), repeat=1)
    return _row(f"3dof_classical_{rate_hz:g}hz", signal.n_samples, seconds, baseline_samples, base_seconds,
                _peak_mb(chain), "washout + IK with exact derivatives + limit check; baseline: per-sample loop")


def bench_3dof_compiled(rate_hz: float, baseline_samples: int) -> dict:
    """The compiled chain (CasADi JIT step over the signal) plus the same limit check."""
    from workbench.tuning.casadi_model import CompiledChain

    study = load_study(ROOT / "studies" / "pneumatic_3dof_paper.toml")
    study = dataclasses.replace(study, input=dataclasses.replace(study.input, sample_rate_hz=rate_hz))
    signal = study.load_signal()
    platform = study.make_platform()
    t0 = time.perf_counter()
    compiled = CompiledChain(study, signal.period_s)
    compile_s = time.perf_counter() - t0

    def chain():
        out = compiled.run(signal)
        check_limits(signal.t_s, platform.actuator_names, platform.rest_actuator_m, out[:, 0:3], out[:, 3:6],
                     out[:, 6:9], study.limits)

    chain()  # first call builds the chunk runner
    seconds = _best_time(chain)
    short = type(signal)(signal.t_s[:baseline_samples], signal.specific_force_mps2[:baseline_samples],
                         signal.angular_velocity_radps[:baseline_samples])
    base_seconds = _best_time(lambda: run_chain(study.cueing, platform, short), repeat=1)
    return _row(f"3dof_compiled_{rate_hz:g}hz", signal.n_samples, seconds, baseline_samples, base_seconds,
                _peak_mb(chain), "the same chain, its chunk loop " + (f"compiled to C (CasADi JIT, {compile_s:.2f} s once)"
                if compiled.compiled else "in CasADi's virtual machine (no gcc found)")
                + " and run in 4096-sample chunks; baseline: per-sample loop")


def bench_long_drive(minutes: float) -> dict:
    """The default drive repeated to ``minutes`` at 1 kHz, streamed through the compiled chain:
    only running peaks are kept (memory independent of the length)."""
    from workbench.sources.motion import MotionSignal
    from workbench.tuning.casadi_model import CompiledChain

    study = load_study(ROOT / "studies" / "pneumatic_3dof_paper.toml")
    study = dataclasses.replace(study, input=dataclasses.replace(study.input, sample_rate_hz=1000.0))
    one = study.load_signal()
    reps = int(np.ceil(minutes * 60.0 / one.duration_s))
    n = reps * (one.n_samples - 1) + 1
    f = np.vstack([one.specific_force_mps2[:-1]] * reps + [one.specific_force_mps2[-1:]])
    w = np.vstack([one.angular_velocity_radps[:-1]] * reps + [one.angular_velocity_radps[-1:]])
    signal = MotionSignal(np.arange(n) * one.period_s, f, w)
    compiled = CompiledChain(study, one.period_s)
    rest = study.make_platform().rest_actuator_m

    def stream():
        peaks = np.zeros(9)
        for _, part in compiled.stream(signal):
            part = np.abs(np.hstack([part[:, 0:3] - rest, part[:, 3:9]]))
            np.maximum(peaks, part.max(axis=0), out=peaks)
        return peaks

    t0 = time.perf_counter()
    stream()
    seconds = time.perf_counter() - t0
    return _row(f"3dof_compiled_{minutes:g}min_1khz_stream", n, seconds, n, None, _peak_mb(stream),
                f"{n} samples ({n / 3.6e6:.2f} h at 1 kHz) in {seconds:.1f} s, streamed in 4096-sample chunks "
                "(peak memory excludes the input signal itself)")


def bench_3dof_tracked(baseline_samples: int) -> dict:
    study = load_study(ROOT / "studies" / "pneumatic_3dof_tracked.toml")
    signal = study.load_signal()
    cueing, platform = study.make_cueing(), study.make_platform()
    tracker = study.make_tracker(platform.rest_actuator_m, signal.period_s)

    def chain():
        traj = platform.realise(cueing.run(signal).motion)
        tr = tracker.track(traj.t_s, traj.actuator_m, traj.actuator_mps, traj.actuator_mps2)
        platform.follow(traj.t_s, tr.position_m, tr.velocity_mps, tr.acceleration_mps2)

    seconds = _best_time(chain, repeat=2)
    n = baseline_samples
    short = type(signal)(signal.t_s[:n], signal.specific_force_mps2[:n], signal.angular_velocity_radps[:n])

    def baseline():
        legs, v, a, _ = run_chain(study.cueing, platform, short)
        tracker.track(short.t_s, legs, v, a)

    return _row("3dof_classical_ruckig", signal.n_samples, seconds, n, _best_time(baseline, repeat=1), _peak_mb(chain),
                "with Ruckig tracking and forward kinematics of motion; baseline: per-sample chain + the same tracker")


def bench_ruckig(axes: int, steps: int = 3000) -> dict:
    lim = AxisLimits(-0.1, 0.1, 0.2, 2.0, 20.0)
    rng = np.random.default_rng(0)
    t = np.arange(steps) * 0.01
    ref = np.repeat(rng.uniform(-0.15, 0.15, size=(steps // 50 + 1, axes)), 50, axis=0)[:steps]
    tracker = RuckigTracker((lim,) * axes, 0.01)
    seconds = _best_time(lambda: tracker.track(t, ref, np.zeros_like(ref), np.zeros_like(ref)))
    python = RuckigTracker((lim,) * axes, 0.01, native=False)
    python_s = _best_time(lambda: python.track(t, ref, np.zeros_like(ref), np.zeros_like(ref)), repeat=1)

    def plain():  # Ruckig's own online update per control cycle, no safety filter
        otg, inp, out = ruckig.Ruckig(axes, 0.01), ruckig.InputParameter(axes), ruckig.OutputParameter(axes)
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = [0.2] * axes, [2.0] * axes, [20.0] * axes
        inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0] * axes, [0.0] * axes, [0.0] * axes
        for k in range(steps):
            inp.target_position = list(np.clip(ref[k], -0.1, 0.1))
            inp.target_velocity, inp.target_acceleration = [0.0] * axes, [0.0] * axes
            otg.update(inp, out)
            out.pass_to_input(inp)

    kind = "compiled" if tracker._native is not None else "Python (no g++ found)"
    return _row(f"ruckig_tracker_{axes}_axes", steps * axes, seconds, steps * axes, _best_time(plain), None,
                f"axis-updates/s with the position safety filter ({kind}; its Python implementation: "
                f"{steps * axes / python_s:.3g}/s); baseline: plain Ruckig update from Python, no range guarantee")


def bench_cms(baseline_seconds_of_input: float) -> dict:
    """The robot chain on its reference input, the Monza lap at 250 Hz; the baseline (on the lap's
    first seconds) runs the same chain with every loop in Python: the washout's per-sample loop,
    the Python IK loop, box least squares and safety filter (tests hold each equal to its twin)."""
    from unittest import mock

    from benchmarks.baseline import PerSampleCylindricalWashout
    from workbench import cms
    from workbench.platforms import box_qp, ik_native
    from workbench.tracking import ruckig_native

    study = load_study(ROOT / "studies" / "cms_f1_lap.toml")
    signal = study.load_signal()
    cms.run_cms(study, signal)   # builds (or loads) the compiled parts once
    seconds = _best_time(lambda: cms.run_cms(study, signal), repeat=2)
    n = int(baseline_seconds_of_input / signal.period_s) + 1
    short = type(signal)(signal.t_s[:n], signal.specific_force_mps2[:n], signal.angular_velocity_radps[:n])
    with mock.patch.object(cms, "CylindricalWashout", PerSampleCylindricalWashout), \
            mock.patch.object(ruckig_native, "load", lambda: None), mock.patch.object(ik_native, "load", lambda fn: None), \
            mock.patch.object(box_qp, "_library", lambda: None):
        base_seconds = _best_time(lambda: cms.run_cms(study, short), repeat=1)
    return _row("serial_robot_cylindrical_ik_250hz", signal.n_samples, seconds, n, base_seconds,
                _peak_mb(lambda: cms.run_cms(study, signal)),
                f"Monza lap, {signal.n_samples} periods: cylindrical washout (CasADi) + best-feasible IK (compiled loop: "
                "generated period code, box QP, Ruckig filter) + FK + perception; baseline: every loop in Python")


def bench_tuning(study: str, trials: int, repeat: int = 2) -> dict:
    """Trials per second on ``studies/<study>.toml``, best of ``repeat`` runs of each, --jobs 1
    and --jobs 2 alternating."""
    from workbench.tuning import load_spec, run_tuning

    spec = load_spec(ROOT / "studies" / f"{study}.toml")
    rates = {1: 0.0, 2: 0.0}
    for _ in range(repeat):
        for jobs in (1, 2):
            out = Path(tempfile.mkdtemp(prefix="bench-tune-"))
            try:
                t0 = time.perf_counter()
                run_tuning(spec, out, trials=trials, jobs=jobs)
                rates[jobs] = max(rates[jobs], trials / (time.perf_counter() - t0))
            finally:
                shutil.rmtree(out, ignore_errors=True)
    return _row(f"tune_{study}", rates[2], 1.0, rates[1], 1.0, None,
                f"trials/s with --jobs 2 (samples_per_s) against --jobs 1 (baseline), {trials} trials, best of {repeat}; "
                f"{1 / rates[1]:.2f} s per trial")


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks")
    parser.add_argument("--quick", action="store_true", help="smaller baselines and fewer tuning trials")
    args = parser.parse_args()
    base_n = 600 if args.quick else 2000
    rows = [bench_3dof(100.0, base_n), bench_3dof(1000.0, base_n), bench_3dof_compiled(1000.0, base_n),
            bench_long_drive(6.0 if args.quick else 60.0), bench_3dof_tracked(base_n),
            bench_ruckig(3), bench_ruckig(6), bench_cms(2.0 if args.quick else 8.0),
            bench_tuning("pneumatic_3dof_tune", 8 if args.quick else 150),
            bench_tuning("cms_f1_lap_tune", 4 if args.quick else 24, repeat=1)]
    print(f"{'chain':34} {'samples/s':>12} {'baseline/s':>12} {'speedup':>8} {'peak MB':>8}")
    for r in rows:
        fmt = lambda x, f: format(x, f) if x is not None else "—"
        print(f"{r['chain']:34} {fmt(r['samples_per_s'], '12.4g')} {fmt(r['baseline_samples_per_s'], '12.4g')} "
              f"{fmt(r['speedup'], '8.2f')} {fmt(r['peak_memory_mb'], '8.1f')}")
    path = Path(__file__).resolve().parent / "results.json"
    path.write_text(json.dumps(rows, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
