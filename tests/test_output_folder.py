"""`--out` is checked before any work, and a finished run's results survive a failed write.

Before, an unwritable `--out` (`afile/sub`, `/proc/x`) was a traceback after every trial had
run, a late write failure lost everything not yet written, and `--trials 12` on a 10-trial
scenario silently ran trials 0 and 1 again.
"""

from __future__ import annotations

import errno
import os
import subprocess
import sys

import pytest

from dcl_hil.errors import ConfigError
from dcl_hil.experiment.outdir import OutputWriteError, StagedOutput
from tests.conftest import REPO


def cli(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run(
        [sys.executable, "-m", "dcl_hil", *args],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip


def _refused_before_work(done: subprocess.CompletedProcess, field: str, words: str) -> None:
    assert done.returncode == 2, done.stderr[-2000:]
    assert "Traceback" not in done.stderr
    errors = [ln for ln in done.stderr.splitlines() if ln.startswith("dcl-hil: error:")]
    assert len(errors) == 1 and field in errors[0] and words in errors[0], done.stderr
    assert "trial/s" not in done.stderr and "step/s" not in done.stderr  # no trial has run


SWEEP = ["sweep", "bench-static", "--trials", "1", "--latency", "0", "--loss", "0"]


@pytest.mark.parametrize("command", [["run", "bench-static"], SWEEP])
def test_unwritable_out_is_refused_before_any_trial(tmp_path, command) -> None:
    (tmp_path / "afile").write_text("not a folder")
    done = cli(*command, "--out", str(tmp_path / "afile" / "sub"))
    _refused_before_work(done, "--out", "is a file, not a folder")
    done = cli(*command, "--out", "/proc/x")
    _refused_before_work(done, "--out", "cannot write '/proc/x'")


def test_trials_beyond_the_scenario_are_refused(tmp_path) -> None:
    done = cli("run", "bench-static", "--trials", "2", "--out", str(tmp_path / "out"))
    _refused_before_work(done, "--trials", "not within 1..1")
    assert not (tmp_path / "out").exists()
    done = cli("sweep", "bench-static", "--trials", "3", "--out", str(tmp_path / "out"))
    _refused_before_work(done, "--trials", "not within 1..1")
    assert not any(tmp_path.iterdir())


def test_late_write_failure_keeps_what_was_written_and_says_where(tmp_path, monkeypatch):
    from dcl_hil.eval import plots
    from dcl_hil.experiment.run import run_experiment
    from dcl_hil.link import PRESETS
    from dcl_hil.scenario import load_scenario

    def disk_full(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(plots, "save_all", disk_full)
    out = tmp_path / "results" / "out"
    with pytest.raises(OutputWriteError) as info:
        run_experiment(load_scenario("bench-static"), methods=("DR", "DCL"),
                       link=PRESETS["perfect"], out=out, parallel=False)  # fmt: skip
    msg = str(info.value)
    assert "plots (No space left on device)" in msg, msg
    (kept,) = (tmp_path / "results").glob(".out.partial-*")
    assert f"{kept}/" in msg
    assert not out.exists()  # never a half-complete --out folder
    assert {p.name for p in kept.iterdir()} == {"metrics.json", "table.md", "run", "tum"}
    assert (kept / "run" / "run.mcap").stat().st_size > 10_000


def test_staged_output_claims_early_and_cleans_up_an_aborted_run(tmp_path) -> None:
    target = tmp_path / "a" / "b" / "out"
    with pytest.raises(RuntimeError), StagedOutput(target) as stage:
        assert stage.path.parent == target.parent and stage.path.name.startswith(".out.partial-")
        raise RuntimeError("a trial failed")
    assert not (tmp_path / "a").exists()  # the folders it made for the claim are gone too
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("")
    with pytest.raises(ConfigError, match="exists and is not empty"):
        StagedOutput(tmp_path / "full")
    with pytest.raises(ConfigError, match="exists and is not a folder"):
        StagedOutput(tmp_path / "full" / "x")
    (tmp_path / "empty").mkdir()
    seen = []
    with StagedOutput(tmp_path / "empty") as stage:
        stage.commit(
            [("one", lambda d: (d / "one").write_text("1")), ("two", lambda d: None)],
            lambda k, n, name: seen.append((k, n, name)),
        )
    assert (tmp_path / "empty" / "one").read_text() == "1"
    assert seen == [(0, 2, "one"), (1, 2, "two"), (2, 2, "")]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty", "full"]
