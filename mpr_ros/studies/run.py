"""One run of a study (Algorithm 1 and the paper's test protocol), the same loop for every env, and the runner
of a study's runs, on this machine's process pool or on a Ray cluster.

One run = one method and one seed. The ego trains against opponents drawn uniformly per episode from the
training set and is tested against the unseen test opponent(s) every ``test_every`` env steps; the learning
curve is the moving average of the last ``moving_average`` tests (paper).

Each iteration collects one batch of episodes (an opponent drawn per episode), stores them in phi's buffer B
and makes the learner's updates. d2 is estimated before training with a uniformly random ego (NoRS; every
method logs it, MPR fits phi to it); MPR-RS re-estimates it with the current ego every ``resample_every`` env
steps. The env's module (mpr_ros.studies.push, keep, football) provides what differs, as an ``EnvRun``: its
envs, learner and random streams, one iteration, the d2 estimate, one test and the representations of the
MDS picture.
"""
from __future__ import annotations

import json
import math
import multiprocessing as mp
import numbers
import shutil
import time
from abc import ABC, abstractmethod
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from mpr_ros import plots
from mpr_ros.buffer import EpisodeBatch
from mpr_ros.checkpoint import atomic_write, save_checkpoint
from mpr_ros.distance import joint_action_table
from mpr_ros.envs import env_spec, spec_dict
from mpr_ros.learners.ppo import Collection
from mpr_ros.methods import get_method
from mpr_ros.studies.config import StudyConfig
from mpr_ros.studies.folders import (claim_run, log_invocation, prepare_folder, read_config, run_dir,
                                     run_done, save_npz, study_lock, write_csv, write_json, writing_run)
from mpr_ros.studies.step_counter import StepCounter


# --- episodes ---------------------------------------------------------------------------------------

@dataclass
class Rollout:
    """Episodes played against opponents, with phi's representations when the ego has phi."""

    episodes: EpisodeBatch
    z: np.ndarray | None
    """(N, T+1, D) representation after each observation (an oracle's: what it was told)."""
    collection: Collection | None = None
    """What PPO trains on (a PPO ego's episodes)."""
    goals: np.ndarray | None = None
    """Football: goals conceded per episode."""

    @property
    def returns(self) -> np.ndarray:
        return self.episodes.rewards.sum(axis=1)


class Trajectories:
    """The arrays of ``n`` episodes of ``horizon`` steps, filled as they are played."""

    def __init__(self, n: int, horizon: int, obs_dim: int, action_shape: tuple = (), action_dtype=np.int64):
        self.n, self.horizon = n, horizon
        self.obs = np.empty((n, horizon + 1, obs_dim), np.float32)
        self.actions = np.empty((n, horizon, *action_shape), action_dtype)
        self.opponent_actions = np.empty((n, horizon, *action_shape), action_dtype)
        self.rewards = np.empty((n, horizon), np.float32)
        self.logprobs = np.empty((n, horizon), np.float32)
        self.values = np.empty((n, horizon + 1), np.float32)
        self.z = None
        self.told = False
        """Whether z holds an oracle's told vectors (then they go with the episodes) rather than phi's."""
        self.state = None
        """phi's recurrent state in the episodes being played (None at their start)."""

    def observe(self, learner, obs: np.ndarray, t: int, rows=slice(None), told: np.ndarray | None = None):
        """Observation t of the episodes ``rows`` (a batch of them), recorded, and what the ego's networks
        take beside it, recorded too: ``told`` for an oracle ego (mpr_ros.methods), phi's representation
        z for a learner with phi; None otherwise."""
        self.obs[rows, t] = obs
        if learner is None:
            return None
        if learner.method.oracle:
            z, self.told = torch.as_tensor(told, dtype=torch.float32), True
        else:
            z, self.state = learner.encode_step(obs, self.state)
        if z is not None:
            if self.z is None:
                self.z = np.empty((self.n, self.horizon + 1, z.shape[1]), np.float32)
            self.z[rows, t] = z.numpy()
        return z

    def episodes(self, labels: np.ndarray) -> EpisodeBatch:
        return EpisodeBatch(self.obs, self.actions, self.opponent_actions, self.rewards, labels,
                            self.z if self.told else None)

    def collection(self, raw_actions: np.ndarray | None = None) -> Collection:
        """What PPO trains on; ``raw_actions``: the actions as sampled (default: the actions)."""
        return Collection(self.obs, self.z, self.actions if raw_actions is None else raw_actions,
                          self.logprobs, self.values, self.rewards)


def sample_labels(k: int, num_sample: int) -> np.ndarray:
    """Labels of d2's sampling episodes: episode k * num_sample + i plays training opponent k."""
    return np.repeat(np.arange(k), num_sample)


def joint_action_tables(episodes: EpisodeBatch, k: int, num_actions: int, num_opponent_actions: int
                        ) -> np.ndarray:
    """Joint-action tables (K, A, A_o) of discrete episodes, one per training label."""
    labels = episodes.labels
    return np.stack([joint_action_table(episodes.actions[labels == i], episodes.opponent_actions[labels == i],
                                        num_actions, num_opponent_actions) for i in range(k)])


def scaled_d2(d2: np.ndarray, normalize: bool) -> np.ndarray:
    """d2, divided by its largest entry when normalize is set (not in the paper)."""
    return d2 / d2.max() if normalize and d2.max() > 0 else d2


# --- one run ----------------------------------------------------------------------------------------

class EnvRun(ABC):
    """What one run needs from its env. A subclass is made with (cfg, method, seed) and builds its envs,
    ``learner`` and random streams, ``steps_per_iteration`` and ``opponent_labels``; ``initial_tables`` (None,
    or the joint-action tables of the first estimate) goes into the run's analysis. For an oracle method
    (mpr_ros.methods) it tells the learner about the opponents, a vector whose entries ``told_labels``
    names."""

    learner = None
    steps_per_iteration: int
    opponent_labels: list[str]
    initial_tables: np.ndarray | None = None
    told_labels: tuple[str, ...] = ()

    @abstractmethod
    def estimate_d2(self, learner) -> np.ndarray:
        """d2 between the training opponents (unscaled), from episodes with ``learner`` as the ego, or a
        uniformly random ego for None."""

    @abstractmethod
    def iterate(self, step: int, d2: np.ndarray) -> dict | None:
        """One iteration from env step ``step``: collect, store in B, update; the updates' logs, or None
        when none was made (the last logs stand)."""

    @abstractmethod
    def test(self) -> tuple[float, dict]:
        """One test: (mean return, the metrics row's other test columns)."""

    @abstractmethod
    def representations(self) -> tuple[dict, list]:
        """phi's representations for the MDS picture (analysis arrays) and each training label's reference
        representation (the checkpoint's)."""

    @abstractmethod
    def metadata(self) -> dict:
        """The checkpoint's env-specific metadata: the learner's config, the labels of its values."""

    def close(self) -> None:
        """Release the env (Football's engine)."""


def tensorboard_writer(root: Path, method_name: str, seed: int):
    """A SummaryWriter for one run's curves under ``root``/<method>/seed_<k>, emptied first: a run started
    again after a kill draws its curves anew, not on top of the aborted ones."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError as e:
        raise RuntimeError(f"--tensorboard needs the tensorboard extra ({e}): pip install -r "
                           f"requirements-tensorboard.txt, or MPR_EXTRAS=tensorboard source scripts/venv.sh"
                           ) from e
    folder = Path(root) / method_name / f"seed_{seed}"
    shutil.rmtree(folder, ignore_errors=True)
    return SummaryWriter(str(folder))


PROGRESS_EVERY_S = 1.0
"""Seconds between a run's reports of its env steps to the study's progress bar: a report is an actor call on
Ray and a round trip to the Manager's queue on the local pool, and an iteration can take milliseconds."""


def train_run(make: type[EnvRun], cfg: StudyConfig, method_name: str, seed: int, out: Path, progress=None,
              tensorboard: Path | None = None) -> dict:
    """Algorithm 1 for one method and seed of ``make``'s env; writes the run's folder, returns its result.
    ``tensorboard``: a folder that also gets the metrics rows' scalars as TensorBoard curves while it runs."""
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    method = get_method(method_name)
    board = None if tensorboard is None else tensorboard_writer(tensorboard, method_name, seed)
    env = make(cfg, method, seed)

    # Lines 2-8 of Algorithm 1: the initial estimate with a uniformly random ego.
    d2 = scaled_d2(env.estimate_d2(None), cfg.normalize_d2)
    d2_history = [(0, d2)]

    test_returns, rows, logs = [], [], {}
    step = 0
    next_test, next_resample = cfg.test_every, cfg.resample_every
    start = time.time()
    unreported, reported_at = 0, time.monotonic()
    while step < cfg.total_steps:
        new_logs = env.iterate(step, d2)
        logs = logs if new_logs is None else new_logs
        step += env.steps_per_iteration
        if method.resample and step >= next_resample:
            d2 = scaled_d2(env.estimate_d2(env.learner), cfg.normalize_d2)
            d2_history.append((step, d2))
            next_resample += cfg.resample_every
        while step >= next_test:
            test_return, columns = env.test()
            test_returns.append(test_return)
            rows.append({"step": next_test, "test_return": test_return,
                         "test_return_ma": float(np.mean(test_returns[-cfg.moving_average:])), **columns,
                         "wall_s": round(time.time() - start, 2), **logs})
            if board is not None:
                for key, value in rows[-1].items():
                    if key != "step" and isinstance(value, numbers.Real):
                        board.add_scalar(key, value, rows[-1]["step"])
                board.flush()
            next_test += cfg.test_every
        unreported += env.steps_per_iteration
        if progress is not None and time.monotonic() - reported_at >= PROGRESS_EVERY_S:
            progress.put(unreported)
            unreported, reported_at = 0, time.monotonic()
    if progress is not None and unreported:
        progress.put(unreported)

    analysis = {"d2_steps": np.array([s for s, _ in d2_history]), "d2": np.stack([m for _, m in d2_history])}
    if env.initial_tables is not None:
        analysis["initial_tables"] = env.initial_tables
    reference = None
    if env.learner.phi is not None:
        arrays, reference = env.representations()
        analysis.update(arrays)
    env.close()
    if board is not None:
        board.close()
    with writing_run(out, method_name, seed) as folder:
        save_checkpoint(folder / "checkpoint.safetensors", env.learner.state_dict(), {
            "env": cfg.env, "method": method_name, "seed": seed, **env.metadata(),
            **({"told_labels": list(env.told_labels)} if method.oracle else {}),
            "opponents": env.opponent_labels, "d2": d2.tolist(), "reference_representations": reference,
            "spec": spec_dict(env_spec(cfg.env), env.opponent_labels)})
        atomic_write(folder / "analysis.npz", lambda tmp: save_npz(tmp, analysis))
        write_csv(folder / "metrics.csv", rows)
        result = {"method": method_name, "seed": seed, "final_test_return": rows[-1]["test_return_ma"],
                  "wall_s": round(time.time() - start, 1), "steps": step}
        write_json(folder / "result.json", result)
    return result


# --- where the runs go ----------------------------------------------------------------------------
# Each run is one call of claimed_run in a worker process, on this machine's process pool or as a task on a
# Ray cluster; it trains the run only while it holds the run's claim (mpr_ros.studies.folders), so
# invocations sharing a results folder never train the same run. Ray is imported only when a study asks for
# it (--ray): the local pool runs without it. On a cluster of several machines every node must see the
# results folder at the same path (shared storage) and have this package installed: Ray ships the task, not
# the code.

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
        self._counter = ray.remote(num_cpus=0)(StepCounter).remote()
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


# --- the study --------------------------------------------------------------------------------------

def run_study(cfg: StudyConfig, out: Path, train: Callable, workers: int = 2, quiet: bool = False,
              ray: str | None = None) -> list[dict]:
    """Run every (method, seed) of ``cfg`` not yet done in ``out`` with ``train`` (the env's one-run
    function, train(cfg, method, seed, out, progress)), ``workers`` at a time, or as tasks on the Ray
    cluster ``ray`` (RayPool's address), then write the summary and plots of every run of the
    folder."""
    from tqdm import tqdm

    cfg.validate()
    out = Path(out)
    prepare_folder(out, cfg)
    # seed by seed: a study stopped early has every method at the same number of seeds
    todo = [(m, s) for s in cfg.seeds for m in cfg.methods if not run_done(out, m, s)]
    failures = []
    started = time.time()
    if todo:
        pool = LocalPool(workers, len(todo)) if ray is None else RayPool(ray)
        per_iteration = cfg.num_envs * env_spec(cfg.env).episode_length
        total = len(todo) * math.ceil(cfg.total_steps / per_iteration) * per_iteration
        finished = 0
        try:
            with tqdm(total=total, unit="step", unit_scale=True, disable=quiet,
                      desc=f"{len(todo)} runs") as bar:
                futures = {pool.submit(train, cfg, m, s, out): (m, s) for m, s in todo}
                pending = set(futures)
                while pending:
                    bar.update(pool.steps())
                    for f in [f for f in pending if f.done()]:
                        pending.discard(f)
                        m, s = futures[f]
                        try:
                            r = f.result()
                        except Exception as e:  # one failed run must not lose the others
                            failures.append((m, s, e))
                            bar.write(f"{m} seed {s} FAILED: {e!r}")
                            continue
                        if r is None:
                            bar.write(f"{m} seed {s}: trained by another invocation of this folder")
                        else:
                            finished += 1
                            bar.write(f"{m} seed {s}: final test return {r['final_test_return']:.2f} "
                                      f"({r['wall_s']:.0f} s)")
                    time.sleep(0.2)
                bar.update(pool.steps())
        finally:
            pool.close()
        log_invocation(out, started, finished, pool.workers)
    with study_lock(out):
        results = summarize(out, read_config(out))
    if failures:
        raise RuntimeError(f"{len(failures)} run(s) failed: " +
                           "; ".join(f"{m} seed {s}: {e!r}" for m, s, e in failures))
    return results


def summarize(out: Path, cfg: StudyConfig) -> list[dict]:
    """summary.csv (final test return per method, mean +- std over seeds) and the plots."""
    done = {}
    for m in cfg.methods:
        for s in cfg.seeds:
            f = run_dir(out, m, s) / "result.json"
            if f.exists():
                done.setdefault(m, []).append(json.loads(f.read_text())["final_test_return"])
    rows = [{"method": m, "seeds": len(v), "final_test_return_mean": float(np.mean(v)),
             "final_test_return_std": float(np.std(v))} for m, v in done.items()]
    write_csv(out / "summary.csv", rows)
    plots.learning_curves(out, cfg)
    distances = None
    for name in env_spec(cfg.env).plots:  # the last one's distances (MDS) go into mds_distances.json
        distances = getattr(plots, name)(out, cfg)
    if distances is not None:
        write_json(out / "mds_distances.json", distances)
    return rows
