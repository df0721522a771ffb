"""The rules that keep a shared tuning's total exact (workbench.tuning.ledger), on an in-memory study."""

import socket
import subprocess
import sys

import optuna
import pytest

from workbench.tuning import ledger

State = optuna.trial.TrialState


def _study(states, **attrs_of):
    """A study with one trial per state (numbers 0, 1, ...); ``attrs_of[f"t{n}"]``: its user attrs."""
    study = optuna.create_study()
    for n, state in enumerate(states):
        attrs = attrs_of.get(f"t{n}", {})
        if state == State.WAITING:
            study.enqueue_trial({}, user_attrs=attrs)
            continue
        trial = study.ask()
        for k, v in attrs.items():
            trial.set_user_attr(k, v)
        if state == State.COMPLETE:
            study.tell(trial, 1.0)
        elif state != State.RUNNING:
            study.tell(trial, state=state)
    return study


def test_a_trial_is_admitted_only_while_fewer_than_the_total_live_ones_precede_it():
    study = _study([State.COMPLETE, State.FAIL, State.RUNNING, State.WAITING, State.PRUNED, State.RUNNING])
    trials = study.get_trials(deepcopy=False)
    # live before trial 5: 0 (complete), 1 (failed by the simulation), 2 (running), 3 (queued)
    assert ledger.admitted(trials, 5, total=5) is None
    assert "total of 4 trials was reached" in ledger.admitted(trials, 5, total=4)
    assert ledger.admitted(trials, 0, total=1) is None


def test_an_interrupted_trial_does_not_count_and_its_replacement_does():
    study = _study([State.COMPLETE, State.FAIL, State.COMPLETE], t2={ledger.INTERRUPTED: 1})
    state = ledger.census(study.get_trials(deepcopy=False))
    assert [t.number for t in state.counted] == [0, 2] and [t.number for t in state.live] == [0, 2]


def test_a_second_baseline_is_surplus():
    study = _study([State.WAITING, State.WAITING], t0={"baseline": True}, t1={"baseline": True})
    trials = study.get_trials(deepcopy=False)
    assert ledger.admitted(trials, 1, total=10) == "the baseline is already queued by another worker"
    assert ledger.admitted(trials, 0, total=10) is None


def test_abandon_fails_the_trial_and_queues_its_parameters_naming_it():
    study = optuna.create_study()
    trial = study.ask()
    trial.suggest_float("x", 0.0, 1.0)
    trial.set_user_attr("baseline", True)
    ledger.abandon(study, trial)
    ledger.abandon(study, trial)   # a second observer finds it failed already: nothing more
    first, again = study.get_trials(deepcopy=False)
    assert first.state == State.FAIL and again.state == State.WAITING
    assert again.user_attrs == {"baseline": True, ledger.INTERRUPTED: 0}
    assert again.system_attrs["fixed_params"] == first.params


def test_a_standing_heartbeat_is_dead_after_the_grace_and_a_beating_one_is_not(monkeypatch):
    clock = [1000.0]
    monkeypatch.setattr(ledger.time, "monotonic", lambda: clock[0])
    study = optuna.create_study()
    standing, beating = study.ask(), study.ask()
    for trial, beat in ((standing, 3), (beating, 7)):
        trial.set_user_attr(ledger.WORKER, "1@elsewhere")
        trial.set_user_attr(ledger.HEARTBEAT, beat)
    watch = ledger.StaleWatch(stale_s=60.0)
    running = lambda: study.get_trials(deepcopy=False, states=(State.RUNNING,))
    assert watch.dead(running()) == []
    clock[0] += 59.0
    assert watch.dead(running()) == []
    beating.set_user_attr(ledger.HEARTBEAT, 8)
    clock[0] += 2.0
    assert [t.number for t in watch.dead(running())] == [standing.number]


def test_a_trial_whose_process_on_this_host_is_gone_is_dead_at_once():
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    here = socket.gethostname()
    study = _study([State.RUNNING, State.RUNNING], t0={ledger.WORKER: f"{gone.pid}@{here}"},
                   t1={ledger.WORKER: ledger.worker_id()})
    dead = ledger.StaleWatch().dead(study.get_trials(deepcopy=False, states=(State.RUNNING,)))
    assert [t.number for t in dead] == [0]


@pytest.mark.parametrize("total", [1, 3])
def test_workers_of_one_process_never_pass_the_total(total):
    """Admission over a real ask sequence: every trial created beyond the total is refused."""
    study = optuna.create_study()
    verdicts = []
    for _ in range(total + 3):
        trial = study.ask()
        verdicts.append(ledger.admitted(study.get_trials(deepcopy=False), trial.number, total) is None)
    assert verdicts == [True] * total + [False] * 3


def test_a_running_trial_advances_its_heartbeat_and_names_its_worker(monkeypatch):
    import time

    monkeypatch.setattr(ledger, "HEARTBEAT_S", 0.01)
    study = optuna.create_study()
    trial = study.ask()
    with ledger.heartbeat(trial):
        end = time.monotonic() + 30
        while study.trials[0].user_attrs.get(ledger.HEARTBEAT, 0) < 2 and time.monotonic() < end:
            time.sleep(0.01)
    attrs = study.trials[0].user_attrs
    assert attrs[ledger.HEARTBEAT] >= 2 and attrs[ledger.WORKER] == ledger.worker_id()


def test_a_trial_taken_as_dead_while_it_runs_is_replaced_and_the_total_stays_exact(tmp_path, monkeypatch):
    """A live trial whose heartbeat another machine judged stale is failed and queued again under
    it; when its simulation ends, its report is refused, and the worker goes on: exactly the total."""
    from test_tuning import _tune_study

    from workbench.stopping import StopSignals
    from workbench.tuning import runner

    spec = runner.load_spec(_tune_study(tmp_path, trials=4))
    study = optuna.create_study(sampler=runner._SeededPerTrial(spec))
    evaluate, taken = runner.evaluate, []

    def judged_dead_once(*args, **kwargs):
        outcome = evaluate(*args, **kwargs)
        if not taken:   # what StaleWatch's observer on another machine does meanwhile
            trial = study.get_trials(deepcopy=False, states=(State.RUNNING,))[0]
            taken.append(trial.number)
            ledger.abandon(study, trial)
        return outcome

    monkeypatch.setattr(runner, "evaluate", judged_dead_once)
    with StopSignals() as stop:
        runner._run_trials(study, runner._objective(spec, stop, 4), 4, None, stop)
    state = ledger.census(study.get_trials(deepcopy=False))
    assert len(state.counted) == 4 and all(t.state == State.COMPLETE for t in state.counted)
    assert taken and taken[0] in ledger.interrupted(study.trials)
