"""Where trials run: in this process, in local processes (the default), or as Ray tasks.

A trial is a pure function of its arguments (DESIGN.md "Scale"): no state is shared between
trials, so they may run in any process, in any order, on any machine. The experiment hands an
executor one module-level function and a list of argument tuples and gets the results back in
the list's order, whoever ran each; `done(index, result)` is called in this process once per
finished task, as they finish (the progress bar; `dcl-hil run` writes the first trial's outputs
from it while the other trials still run). Nothing else about the executor is visible to the
experiment.

- `InProcess`: one after another, here (`--jobs 1`).
- `LocalProcesses(jobs)`: a pool of forked processes (spawned where fork is missing), created
  per `map` before any PyBullet client exists in this process, so none is ever inherited.
- `RayTasks(address, jobs)`: one Ray task per trial (each makes and closes its own PyBullet
  DIRECT client in its worker; clients are never shared). Without an address the command starts
  a local cluster on 127.0.0.1 (no dashboard, no usage stats) and stops it when done; that
  cluster's workers import the trial code (`PRELOAD`) as Ray starts them, while the cluster and
  the command are still setting up, instead of inside their first trial.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any

from dcl_hil.errors import ConfigError

KINDS = ("local", "ray")
RAY_INSTALL = "pip install -e '.[ray]' (or pip install 'ray[default]')"
# What every trial task imports (`run.trial_task`; `sweep` imports it too): a forked local process
# inherits it from the command, a Ray worker is a fresh interpreter that must import it.
PRELOAD = ("dcl_hil.experiment.run",)
PRELOAD_VAR = "RAY_preload_python_modules"  # Ray's: modules its raylet's workers import at start

Task = Callable[..., Any]
Done = Callable[[int, Any], None]  # (index of the finished task, its result)


def cores() -> int:
    """Cores this process may use (its affinity, not the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS, Windows
        return os.cpu_count() or 1


class Executor:
    """`map(fn, tasks, done)` → [fn(*args) for args in tasks]; use as a context manager."""

    jobs = 1  # tasks that run at once

    def map(self, fn: Task, tasks: Sequence[tuple], done: Done | None = None) -> list:
        raise NotImplementedError

    def close(self) -> None:
        """Release what the executor started (a local Ray cluster)."""

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class InProcess(Executor):
    def map(self, fn: Task, tasks: Sequence[tuple], done: Done | None = None):
        out = []
        for k, args in enumerate(tasks):
            out.append(fn(*args))
            if done is not None:
                done(k, out[-1])
        return out


class LocalProcesses(Executor):
    def __init__(self, jobs: int) -> None:
        self.jobs = jobs

    def map(self, fn: Task, tasks: Sequence[tuple], done: Done | None = None):
        workers = min(self.jobs, len(tasks))
        if workers <= 1:
            return InProcess().map(fn, tasks, done)
        method = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"
        context = multiprocessing.get_context(method)
        results: list = [None] * len(tasks)
        with ProcessPoolExecutor(workers, mp_context=context) as pool:
            pending = {pool.submit(fn, *args): k for k, args in enumerate(tasks)}
            try:
                while pending:
                    finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for future in finished:
                        k = pending.pop(future)
                        results[k] = future.result()
                        if done is not None:
                            done(k, results[k])
            except BaseException:
                for future in pending:
                    future.cancel()
                raise
        return results


@contextlib.contextmanager
def _environ(name: str, value: str) -> Iterator[None]:
    """`name=value` in this process's environment (inherited by what it starts), unless set."""
    if not value or name in os.environ:
        yield
        return
    os.environ[name] = value
    try:
        yield
    finally:
        del os.environ[name]


class RayTasks(Executor):
    def __init__(self, address: str | None, jobs: int, preload: Sequence[str] = PRELOAD) -> None:
        try:
            import ray
        except ImportError:
            raise ConfigError("--executor", f"ray is not installed: {RAY_INSTALL}") from None
        self._ray = ray
        if address is None:
            os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
            # The raylet starts `jobs` workers when this driver connects and keeps them for every
            # task; with `preload` they import the trial code right then. (A runtime_env setup
            # hook would do it too, but Ray starts no workers ahead for a job with a runtime_env.)
            with _environ(PRELOAD_VAR, ",".join(preload)):
                ray.init(
                    address="local",  # a new cluster, even when one already runs on this machine
                    num_cpus=jobs,
                    include_dashboard=False,
                    _node_ip_address="127.0.0.1",
                    log_to_driver=False,
                    configure_logging=False,
                )
        else:
            try:
                ray.init(address=address, log_to_driver=False, configure_logging=False)
            except ConnectionError as exc:
                raise ConfigError("--ray-address", f"{address!r}: {exc}") from None
        self.jobs = max(1, int(ray.cluster_resources().get("CPU", jobs)))

    def map(self, fn: Task, tasks: Sequence[tuple], done: Done | None = None):
        remote = self._ray.remote(num_cpus=1)(fn)
        refs = [remote.remote(*args) for args in tasks]
        index = {ref: k for k, ref in enumerate(refs)}
        results: list = [None] * len(tasks)
        pending = list(refs)
        while pending:
            finished, pending = self._ray.wait(pending, num_returns=1)
            k = index[finished[0]]
            results[k] = self._ray.get(finished[0])
            if done is not None:
                done(k, results[k])
        return results

    def close(self) -> None:
        self._ray.shutdown()


def make_executor(
    kind: str = "local", jobs: int | None = None, address: str | None = None
) -> Executor:
    """The executor a command's `--executor`, `--jobs` and `--ray-address` ask for."""
    check_options(kind, jobs, address)
    jobs = cores() if jobs is None else jobs
    if kind == "ray":
        return RayTasks(address, jobs)
    return InProcess() if jobs == 1 else LocalProcesses(jobs)


def check_options(kind: str, jobs: int | None, address: str | None) -> None:
    """Mistakes in those options, as a one-line `ConfigError` (before any work is started)."""
    if jobs is not None and jobs < 1:
        raise ConfigError("--jobs", f"{jobs!r} must be at least 1")
    if kind not in KINDS:
        raise ConfigError("--executor", f"{kind!r} is not one of {list(KINDS)}")
    if address is not None and kind != "ray":
        raise ConfigError("--ray-address", "only applies with --executor ray")
