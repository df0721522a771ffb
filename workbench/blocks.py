"""A long run in blocks of samples: ``chain.run_study``'s chain and report figures in memory
that does not grow with the run.

A run goes in blocks where its cueing algorithm cues block by block, its state carried over
(``CueingAlgorithm.blocks``), and its platform realises each block alone (``Platform.blockwise``:
ideal legs). Each block's arrays are made, evaluated and handed on (``on_block``: the files
that hold them) and let go: the limits are checked as they come (``RunningLimits``), the
perception sensors carry their states (``Perceiver``), the fidelity figures add up
(``evaluation.running``). The figures equal the whole run's to round-off (tests/test_blocks.py).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from workbench import budget
from workbench.chain import (
    RunFigures,
    Verdict,
    at_control_period,
    check_command,
    check_realisation,
    pose_ranges,
)
from workbench.cueing.base import CueingAlgorithm, CueingResult
from workbench.errors import InputError
from workbench.evaluation.fidelity import lag_bound
from workbench.evaluation.limits import LimitCheck, RunningLimits
from workbench.evaluation.perception import Perceiver, perception_code_path, tilt_rate_above
from workbench.evaluation.running import Comparison, FidelityFigures, PerceptionFigures, Stream
from workbench.platforms.base import Platform, Realisation
from workbench.sources.motion import MotionSignal
from workbench.stopping import check_stop
from workbench.study import Study

__all__ = ["BLOCK_SAMPLES", "Block", "PerceptionSummary", "RunSummary", "goes_in_blocks", "run_in_blocks"]

BLOCK_SAMPLES = 1 << 16
"""Samples per block (65.5 s at 1 kHz; a block's arrays take about 80 MB)."""


@dataclass(frozen=True, eq=False)
class Block:
    """The arrays of samples i0 .. i0 + n - 1 of a run of ``n_run`` samples, as
    ``chain.RunResult`` holds a whole run's: the vehicle motion, the command, the motion made,
    and the perceived cues (n, 6) of the vehicle's occupant and of the rider."""

    i0: int
    n_run: int
    signal: MotionSignal
    platform: Platform
    cueing: CueingResult
    realisation: Realisation
    perceived_vehicle: np.ndarray
    perceived_simulator: np.ndarray


@dataclass(frozen=True)
class PerceptionSummary:
    """``perception.PerceptionResult``'s figures without its arrays."""

    metrics: tuple[PerceptionFigures, ...]
    tilt_rate_above_threshold_share: dict[str, float]


@dataclass(frozen=True, eq=False)
class RunSummary(Verdict):
    """What a run in blocks computed: ``chain.RunResult``'s figures (the same names; the
    signal is the whole input's), without the arrays."""

    study: Study
    signal: MotionSignal
    platform: Platform
    cueing_params: object
    code_path: dict[str, str]
    notes: tuple[str, ...]
    diagnostics: dict
    limits: LimitCheck
    fidelity: tuple[FidelityFigures, ...]
    vehicle_fidelity: tuple[FidelityFigures, ...]
    perception: PerceptionSummary
    figures: RunFigures
    reference_limits = None   # what a blockwise platform has none of (``Platform.blockwise``)
    tolerances = ()
    commanded_fidelity = None

    @property
    def phase_limits(self) -> dict[str, LimitCheck]:
        return {}

    @property
    def t_s(self) -> np.ndarray:
        return self.signal.t_s


def goes_in_blocks(study: Study) -> bool:
    """Whether a run of ``study`` longer than a block goes in blocks: its platform realises
    blocks alone and its cueing algorithm cues by blocks (the one rule ``run_in_blocks`` and
    the budget of `workbench run` follow)."""
    return _chain(study) is not None


def _chain(study: Study):
    """(platform, cueing algorithm) of ``study`` where its runs go in blocks, else None."""
    try:
        platform = study.platform.build()
        algorithm = study.cueing.build(platform, study)
    except InputError as exc:
        raise InputError(f"{study.path}: {exc}") from None
    cues_by_blocks = type(algorithm).blocks is not CueingAlgorithm.blocks
    return (platform, algorithm) if platform.blockwise and cues_by_blocks else None


def run_in_blocks(study: Study, signal: MotionSignal | None = None,
                  on_block: Callable[[Block], None] | None = None,
                  block_samples: int | None = None) -> RunSummary | None:
    """``study`` on ``signal`` (default: the study's input, budgeted as a run in blocks) in
    blocks of ``block_samples`` (default ``BLOCK_SAMPLES``; at least two delay bounds), each
    handed to ``on_block`` when made; None where the chain does not go in blocks
    (``goes_in_blocks``) or the run is not longer than a block (then ``chain.run_study``, at
    most ``BLOCK_SAMPLES`` samples). InputError as ``run_study`` raises it."""
    chain = _chain(study)
    if chain is None:
        return None
    platform, algorithm = chain
    if signal is None:
        with budget.in_blocks():
            signal = study.load_signal()
    try:
        signal = at_control_period(signal, platform)
        n = signal.n_samples
        bound = lag_bound(n, signal.period_s)
        size = max(BLOCK_SAMPLES if block_samples is None else int(block_samples), 2 * bound, 2)
        while n % size == 1:   # no block of a single sample
            size += 1
        blocks = algorithm.blocks(signal, size) if n > size else None
        if blocks is None:
            return None
        run = _Evaluation(study, signal, platform, bound)
        for i0 in range(0, n, size):
            check_stop()   # a stop signal ends the run between blocks, before the next is cued
            block = run.add(i0, next(blocks))
            if on_block is not None:
                on_block(block)
        return run.summary(algorithm.params, f"in {run.count} blocks of {size} samples (blocks.py)")
    except InputError as exc:
        raise InputError(f"{study.path}: {exc}") from None


class _Evaluation:
    """``chain.run_study``'s realisation and ``RunResult``'s figures, a block at a time."""

    def __init__(self, study: Study, signal: MotionSignal, platform: Platform, bound: int):
        self.study, self.signal, self.platform = study, signal, platform
        t, n, dt = signal.t_s, signal.n_samples, signal.period_s
        self.limits = RunningLimits(platform.axes, float((t[-1] - t[0]) / (n - 1)))   # as check_axes
        self.streams = {name: Stream(bound) for name in ("desired", "vehicle", "felt", "vehicle_perceived",
                                                         "perceived")}
        s, thresholds = self.streams, study.perception.thresholds
        self.comparisons = {
            "fidelity": Comparison(s["desired"], s["felt"], dt, change=True),
            "vehicle_fidelity": Comparison(s["vehicle"], s["felt"], dt),
            "perception": Comparison(s["vehicle_perceived"], s["perceived"], dt, thresholds=thresholds)}
        self.ranges: dict[str, dict[str, list[float]]] = {}
        self.tilt_above = np.zeros(2)
        self.perceivers = self.rests = None
        self.count, self.code_path, self.notes, self.diagnostics = 0, {}, (), []

    def add(self, i0: int, cue: CueingResult) -> Block:
        """Realise and evaluate the command of samples i0 .. (``cue``)."""
        platform, model, dt = self.platform, self.study.perception, self.signal.period_s
        k = len(cue.motion.t_s)
        check_command(cue)
        real = platform.realise(cue.motion, self.study.cueing.gravity_mps2)
        check_realisation(real, platform)
        made = real.motion
        if (real.phases or real.reference is not None or real.deviations or real.braking is not None
                or real.commanded_cues is not None or cue.axes is not None):
            raise RuntimeError(f"{type(platform).__name__} is not blockwise: its realisation carries "
                               "phases, references, deviations, braking or commanded cues, or the "
                               "command is planned in its axes")
        self.diagnostics.append(real.diagnostics)
        if len(self.diagnostics) == 1:
            platform.merged_diagnostics(self.diagnostics)   # its figures merge: known before the run
        vehicle = self.signal.cues[i0:i0 + k]
        if self.perceivers is None:
            self.perceivers = (Perceiver(model, dt, vehicle[0]), Perceiver(model, dt, real.felt_cues[0]))
        last = i0 + k == self.signal.n_samples
        perceived = tuple(p(cues, last) for p, cues in zip(self.perceivers, (vehicle, real.felt_cues)))
        if self.rests is None:   # the specific forces' rest cues, as perception_metrics takes them out
            self.rests = tuple(np.concatenate([p[0, :3], np.zeros(3)]) for p in perceived)
        self.limits.add(made.t_s, made.position, made.velocity, made.acceleration)
        for name, x in (("desired", cue.desired_cues), ("vehicle", vehicle), ("felt", real.felt_cues),
                        ("vehicle_perceived", perceived[0] - self.rests[0]),
                        ("perceived", perceived[1] - self.rests[1])):
            self.streams[name].feed(x)
        for comparison in self.comparisons.values():
            comparison.update()
        for key, pose in (("commanded", real.commanded_pose), ("made", real.pose)):
            part, before = pose_ranges(pose), self.ranges.get(key)
            self.ranges[key] = part if before is None else {
                d: [min(before[d][0], lo), max(before[d][1], hi)] for d, (lo, hi) in part.items()}
        self.tilt_above += np.count_nonzero(tilt_rate_above(model, cue.channels["tilt_euler_rate_radps"]),
                                            axis=0)
        self.count += 1
        self.code_path, self.notes = {**cue.code_path, **real.code_path}, real.notes
        part = MotionSignal(self.signal.t_s[i0:i0 + k], self.signal.specific_force_mps2[i0:i0 + k],
                            self.signal.angular_velocity_radps[i0:i0 + k])
        return Block(i0, self.signal.n_samples, part, platform, cue, real, *perceived)

    def summary(self, cueing_params, how: str) -> RunSummary:
        """The run's figures; ``how``: the run's code path."""
        n, model = self.signal.n_samples, self.study.perception
        code_path = {**self.code_path, "perception": perception_code_path(model, self.signal.period_s),
                     "run": how}
        perception = PerceptionSummary(self.comparisons["perception"].figures(),
                                       {"roll": float(self.tilt_above[0] / n),
                                        "pitch": float(self.tilt_above[1] / n)})
        return RunSummary(self.study, self.signal, self.platform, cueing_params, code_path, self.notes,
                          self.platform.merged_diagnostics(self.diagnostics),
                          self.limits.result(), self.comparisons["fidelity"].figures(),
                          self.comparisons["vehicle_fidelity"].figures(), perception,
                          RunFigures(self.ranges, {}, None, {}))
