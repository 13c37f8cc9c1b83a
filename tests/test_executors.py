"""Trials on any executor give the same results: in this process, in J local processes, as Ray
tasks on a cluster started the way a user would (`ray start --head` on 127.0.0.1).

The scenario is the paper's experiment cut to three trials of 3 s, so every trial still goes
through the whole byte path and every method; `cpu_s` is a timing, not a result, and is left
out of the comparisons."""

from __future__ import annotations

import json
import os
import pathlib
import socket
import subprocess
import sys

import pytest
import yaml

from dcl_hil.cli import main as cli_main
from dcl_hil.experiment import sweep
from dcl_hil.experiment.executor import (
    PRELOAD,
    PRELOAD_VAR,
    InProcess,
    LocalProcesses,
    make_executor,
)
from dcl_hil.experiment.run import run_experiment
from dcl_hil.link import LinkConfig
from dcl_hil.scenario import load_scenario

REPO = pathlib.Path(__file__).resolve().parents[1]
RAY_BOUND_S = 300  # each step of the Ray test (start, run, stop); a loaded 2-core box needs ~100


@pytest.fixture(scope="module")
def short_yaml(tmp_path_factory) -> pathlib.Path:
    data = yaml.safe_load((REPO / "dcl_hil" / "scenarios" / "paper-experiment.yaml").read_text())
    data["name"] = "paper-short"
    data["protocol"].update(trials=3, steps=18)  # 3 s each
    data["trials"] = data["trials"][:3]
    path = tmp_path_factory.mktemp("scenario") / "short.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _metrics_json(scenario, executor, progress=None) -> str:
    metrics = run_experiment(scenario, link=LinkConfig.from_scenario(scenario.link),
                             executor=executor, progress=progress)  # fmt: skip
    assert metrics["trials"] == 3 and len(metrics["per_trial"]) == 3
    del metrics["cpu_s"]
    return json.dumps(metrics, sort_keys=True)


@pytest.fixture(scope="module")
def serial_metrics(short_yaml) -> str:
    return _metrics_json(load_scenario(short_yaml), InProcess())


def test_metrics_do_not_depend_on_the_number_of_jobs(short_yaml, serial_metrics):
    scenario = load_scenario(short_yaml)
    for jobs in (2, 3):
        ticks: list[int] = []
        assert _metrics_json(scenario, LocalProcesses(jobs), ticks.append) == serial_metrics, jobs
        assert ticks == [1, 2, 3], jobs  # one tick per finished trial, wherever it ran


def test_sweep_does_not_depend_on_the_number_of_jobs(short_yaml):
    scenario = load_scenario(short_yaml)
    base = LinkConfig.from_scenario(scenario.link)
    runs = []
    for executor in (InProcess(), LocalProcesses(2)):
        ticks: list[int] = []
        result = sweep.sweep(scenario, [0.0, 0.2], [0.0, 0.3], base=base, trials=3,
                             executor=executor, progress=lambda t=ticks: t.append(1))  # fmt: skip
        assert len(ticks) == 3  # one bar over the trials
        runs.append(json.dumps(result, sort_keys=True))
    assert runs[0] == runs[1]


@pytest.mark.parametrize(
    ("argv", "field"),
    [
        (["run", "--jobs", "0"], "--jobs"),
        (["sweep", "--jobs", "-2"], "--jobs"),
        (["run", "--ray-address", "127.0.0.1:6379"], "--ray-address"),
    ],
)
def test_bad_executor_options_are_one_line_config_errors(argv, field, tmp_path, capsys):
    assert cli_main([*argv, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("dcl-hil: error: " + field) and "\n" not in err
    assert not (tmp_path / "out").exists()


def test_ray_missing_says_how_to_install_it(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    with pytest.raises(Exception, match=r"pip install -e '\.\[ray\]'"):
        make_executor("ray")
    assert cli_main(["run", "--executor", "ray", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "--executor: ray is not installed: pip install -e '.[ray]'" in err
    assert not (tmp_path / "out").exists()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.serial  # a Ray head's start-up times out beside a busy second worker
def test_ray_cluster_gives_the_same_metrics_as_local_processes(short_yaml, serial_metrics,
                                                               tmp_path):  # fmt: skip
    ray_cli = pathlib.Path(sys.executable).with_name("ray")
    env = dict(os.environ, PYTHONPATH=str(REPO), RAY_USAGE_STATS_ENABLED="0")
    env[PRELOAD_VAR] = ",".join(PRELOAD)  # as docs/scale.md has it
    port = _free_port()
    start = [str(ray_cli), "start", "--head", "--node-ip-address", "127.0.0.1",
             "--port", str(port), "--num-cpus", "2", "--include-dashboard=false",
             "--disable-usage-stats"]  # fmt: skip
    try:
        started = subprocess.run(start, env=env, capture_output=True, text=True,
                                 timeout=RAY_BOUND_S)  # fmt: skip
        assert started.returncode == 0, started.stderr[-3000:]
        out = tmp_path / "out"
        done = subprocess.run(
            [sys.executable, "-m", "dcl_hil", "run", str(short_yaml), "--executor", "ray",
             "--ray-address", f"127.0.0.1:{port}", "--json", "--out", str(out)],
            cwd=REPO, env=env, capture_output=True, text=True, timeout=RAY_BOUND_S,
        )  # fmt: skip
        assert done.returncode == 0, done.stderr[-3000:]
    finally:
        subprocess.run([str(ray_cli), "stop", "--force"], env=env, capture_output=True,
                       timeout=RAY_BOUND_S)  # fmt: skip
    printed = json.loads(done.stdout)
    written = json.loads((out / "metrics.json").read_text())
    for metrics in (printed, written):
        del metrics["cpu_s"]
        assert json.dumps(metrics, sort_keys=True) == serial_metrics


_PRELOAD_PROBE = """
import json, os, sys
from dcl_hil.experiment.executor import PRELOAD, PRELOAD_VAR, RayTasks

def trial_code_loaded():  # defined here, pickled by value: it imports nothing of the trial code
    import os, sys
    return os.getpid(), all(name in sys.modules for name in PRELOAD)

with RayTasks(None, 2) as executor:
    leaked = PRELOAD_VAR in os.environ  # only the cluster's own processes may get it
    seen = executor.map(trial_code_loaded, [()] * 4)
print(json.dumps({"leaked": leaked, "seen": seen}))
"""


@pytest.mark.serial  # a local Ray cluster of its own; never beside the test above
def test_a_local_ray_cluster_s_workers_have_the_trial_code_before_their_first_task():
    """In a process of its own, as `dcl-hil run --executor ray` is: a Ray driver left in the
    test process would share it with every later test."""
    env = {k: v for k, v in os.environ.items() if k != PRELOAD_VAR}
    env.update(PYTHONPATH=str(REPO), RAY_USAGE_STATS_ENABLED="0")
    done = subprocess.run([sys.executable, "-c", _PRELOAD_PROBE], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=RAY_BOUND_S)  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    probe = json.loads(done.stdout.strip().splitlines()[-1])
    assert not probe["leaked"]
    assert all(loaded for _, loaded in probe["seen"]), probe["seen"]
