"""Where a study's runs go: a process pool on this machine, or tasks on a Ray cluster.

Either way each run is one call of ``claimed_run`` in a worker process, which trains the run only while it
holds the run's claim (mpr_ros.studies.folders), so invocations sharing a results folder never train the
same run. A pool hands out concurrent.futures futures and counts the env steps its runs report, for the
progress bar.

Ray is imported only when a study asks for it (``--ray``), so the local pool runs without it. On a cluster
of several machines every node must see the results folder at the same path (shared storage) and have this
package installed: Ray ships the task, not the code.
"""
from __future__ import annotations

import multiprocessing as mp
from concurrent.futures import Future, ProcessPoolExecutor
from pathlib import Path
from typing import Callable

from mpr_ros.studies.config import StudyConfig
from mpr_ros.studies.folders import claim_run, run_done

RAY_RETRIES = 3
"""How often Ray starts a run again whose worker died (killed, out of memory, its node lost)."""


def claimed_run(train: Callable, cfg: StudyConfig, method: str, seed: int, out: Path, progress
                ) -> dict | None:
    """train(cfg, method, seed, out, progress)'s result, or None when another process is training the run
    or has finished it."""
    with claim_run(out, method, seed) as claimed:
        if not claimed or run_done(out, method, seed):
            return None
        return train(cfg, method, seed, out, progress)


class LocalPool:
    """``workers`` processes on this machine, no more than the ``runs`` to make; spawned, not forked (a fork
    copies this process's threads' locks, torch's among them)."""

    def __init__(self, workers: int, runs: int):
        self.workers = workers
        ctx = mp.get_context("spawn")
        self._manager = ctx.Manager()
        self._queue = self._manager.Queue()
        self._pool = ProcessPoolExecutor(max_workers=min(workers, runs), mp_context=ctx)

    def submit(self, train: Callable, cfg: StudyConfig, method: str, seed: int, out: Path) -> Future:
        return self._pool.submit(claimed_run, train, cfg, method, seed, out, self._queue)

    def steps(self) -> int:
        """Env steps reported by the runs since the last call."""
        n = 0
        while not self._queue.empty():
            n += self._queue.get()
        return n

    def close(self) -> None:
        self._pool.shutdown()
        self._manager.shutdown()


class _StepCounter:
    """The Ray actor the runs report their env steps to."""

    def __init__(self):
        self._steps = 0

    def add(self, n: int) -> None:
        self._steps += n

    def take(self) -> int:
        n, self._steps = self._steps, 0
        return n


class _RayProgress:
    """What a run on Ray reports its steps to (train's ``progress``): the counter actor, without waiting for
    its answer, so reporting costs the run no round trip."""

    def __init__(self, counter):
        self._counter = counter

    def put(self, n: int) -> None:
        self._counter.add.remote(n)


class RayPool:
    """Ray tasks, one CPU each. ``address``: 'auto' (the cluster this machine belongs to), a cluster's
    address ('HOST:6379', 'ray://HOST:10001'), or 'local:N' (a cluster of N CPUs on this machine, started
    here and stopped by close). A process already connected to Ray keeps its connection."""

    def __init__(self, address: str):
        try:
            import ray
        except ImportError as e:
            raise RuntimeError(f"--ray needs the ray extra ({e}): pip install -r requirements-ray.txt, or "
                               f"MPR_EXTRAS=ray source scripts/venv.sh") from e
        self._ray = ray
        self._owned = not ray.is_initialized()
        if self._owned:
            if address.startswith("local:"):
                ray.init(num_cpus=int(address.removeprefix("local:")), include_dashboard=False)
            else:
                try:
                    ray.init(address=address)
                except ConnectionError as e:
                    raise RuntimeError(f"no Ray cluster at --ray {address}: {e}") from e
        self.workers = int(ray.cluster_resources().get("CPU", 0))
        self._counter = ray.remote(num_cpus=0)(_StepCounter).remote()
        self._run = ray.remote(num_cpus=1, max_retries=RAY_RETRIES)(claimed_run)

    def submit(self, train: Callable, cfg: StudyConfig, method: str, seed: int, out: Path) -> Future:
        return self._run.remote(train, cfg, method, seed, Path(out).absolute(),
                                _RayProgress(self._counter)).future()

    def steps(self) -> int:
        return self._ray.get(self._counter.take.remote())

    def close(self) -> None:
        self._ray.kill(self._counter)
        if self._owned:
            self._ray.shutdown()


def parse_ray_address(text: str) -> str:
    """--ray's value, checked: 'local:N' must name a positive number of CPUs."""
    if text.startswith("local:"):
        n = text.removeprefix("local:")
        if not n.isdigit() or int(n) < 1:
            raise ValueError(f"--ray local:N takes a positive number of CPUs, got {text!r}")
    elif not text:
        raise ValueError("--ray takes 'auto', a cluster address or local:N")
    return text
