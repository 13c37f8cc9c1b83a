"""The first trial's outputs are written while the other trials run, and never cost the results.

Before, `dcl-hil run` drew its figures and wrote its bag only after the last trial, on cores the
trials had left idle; now they are written as soon as the first trial is back from the executor.
A failure there is reported only once the results (metrics.json, table.md) are on disk.
"""

from __future__ import annotations

import pathlib

import pytest
import yaml

from dcl_hil.experiment.executor import Executor
from dcl_hil.experiment.outdir import OutputWriteError, StagedOutput
from dcl_hil.experiment.run import run_experiment
from dcl_hil.link import LinkConfig
from dcl_hil.scenario import load_scenario
from tests.conftest import REPO

FIRST_TRIAL_FILES = ("trajectories.png", "errors_robot1.png", "nees.png", "run/run.mcap")


def test_an_unforeseen_failure_ahead_is_raised_after_the_results_are_written(tmp_path) -> None:
    def broken(d: pathlib.Path) -> None:
        raise ValueError("a figure could not be drawn")

    never = []
    with pytest.raises(ValueError, match="could not be drawn") as caught, StagedOutput(
        tmp_path / "out"
    ) as stage:  # fmt: skip
        stage.write([("plots", broken), ("tum/", lambda d: never.append(d))])
        stage.commit([("metrics.json", lambda d: (d / "metrics.json").write_text("{}"))])
    assert (stage.path / "metrics.json").read_text() == "{}"  # the results survive
    assert never == [] and not (tmp_path / "out").exists()
    assert any(str(stage.path) in note for note in caught.value.__notes__)


def test_a_failed_write_ahead_is_named_by_commit(tmp_path) -> None:
    def full(d: pathlib.Path) -> None:
        raise OSError(28, "No space left on device")

    with pytest.raises(OutputWriteError, match=r"plots \(No space left"), StagedOutput(
        tmp_path / "out"
    ) as stage:  # fmt: skip
        stage.write([("plots", full), ("tum/", lambda d: (d / "tum").mkdir())])
        stage.commit([("metrics.json", lambda d: (d / "metrics.json").write_text("{}"))])
    assert sorted(p.name for p in stage.path.iterdir()) == ["metrics.json", "tum"]


class _Watched(Executor):
    """Two trials 'at once' (as far as the experiment can tell), run here one after the other;
    records which first-trial outputs were on disk before the second trial started."""

    jobs = 2

    def __init__(self, stage: StagedOutput) -> None:
        self.stage, self.seen = stage, []

    def map(self, fn, tasks, done=None):
        out = []
        for k, args in enumerate(tasks):
            self.seen.append([f for f in FIRST_TRIAL_FILES if (self.stage.path / f).exists()])
            out.append(fn(*args))
            done(k, out[-1])
        return out


def test_first_trial_outputs_are_written_while_later_trials_run(tmp_path) -> None:
    data = yaml.safe_load((REPO / "dcl_hil" / "scenarios" / "paper-experiment.yaml").read_text())
    data["protocol"].update(trials=2, steps=12)  # 2 s each
    data["trials"] = data["trials"][:2]
    path = tmp_path / "short.yaml"
    path.write_text(yaml.safe_dump(data))
    scenario = load_scenario(path)
    shown = []
    with StagedOutput(tmp_path / "out") as stage:
        executor = _Watched(stage)
        run_experiment(scenario, link=LinkConfig.from_scenario(scenario.link), out=stage,
                       executor=executor, methods=("DR", "DCL"),
                       write_progress=lambda *step: shown.append(step))  # fmt: skip
    assert executor.seen == [[], list(FIRST_TRIAL_FILES)]
    names = ["plots", "run/run.mcap", "tum/", "metrics.json", "table.md", ""]
    assert shown == [(k, 5, name) for k, name in enumerate(names)]  # one bar over all outputs
    for name in (*FIRST_TRIAL_FILES, "metrics.json", "table.md", "tum/robot1_dcl.tum"):
        assert (tmp_path / "out" / name).is_file(), name
