"""The study: Algorithm 1 (joint training of MPR and RL) and the paper's test protocol.

    python -m mpr_ros.study --preset paper --out results/push
    python -m mpr_ros.study --methods dqn,dqn+mpr-nors --seeds 0,1 --total-steps 20000 --out /tmp/r
    python -m mpr_ros.study --env keep --preset paper --out results/keep
    python -m mpr_ros.study --env football --preset paper --out results/football   # the football extra

Three envs: Push (discrete actions, DQN, symmetric-KL d2; this module), Keep (continuous actions, PPO,
sliced-Wasserstein d2; one run is mpr_ros/study_keep.py) and 1v1 Football (discrete actions, PPO,
symmetric-KL d2 against the shooter pool; mpr_ros/study_football.py). All share the command line, the
results folder, resuming, the progress bar and the plots.

One run = one method and one seed. The ego trains against opponents drawn uniformly per episode
from the training set and is tested against the unseen test opponent every ``test_every`` env
steps; the learning curve is the moving average of the last ``moving_average`` tests (paper).

Batched Algorithm 1: each iteration collects one episode in each of ``num_envs`` envs (an opponent
drawn per env), stores them in the buffer B, then makes one update of the Q-network and phi per
``train_frequency`` env steps collected. MPR estimates the joint-action tables with a uniformly
random ego before training (NoRS); MPR-RS re-estimates them with the current epsilon-greedy ego
every ``resample_every`` env steps.

Results folder (one per study; a folder holding a different study is refused, never overwritten,
and a folder holding the same study resumes where it stopped):
    config.json                          the study config
    runs/<method>/seed_<k>/metrics.csv   one row per test
    runs/<method>/seed_<k>/checkpoint.safetensors, analysis.npz, result.json (written last: done)
    summary.csv, curves.png, mds.png, mds_distances.json, heatmaps.png (Push)
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import multiprocessing as mp
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from mpr_ros import plots
from mpr_ros.buffer import EpisodeBatch, EpisodeBuffer
from mpr_ros.checkpoint import atomic_write, save_checkpoint
from mpr_ros.distance import joint_action_table, kl_d2_matrix
from mpr_ros.envs import env_names, env_spec, push, spec_dict
from mpr_ros.learners.dqn import DQN, DQNConfig, linear_schedule
from mpr_ros.learners.ppo import PPOConfig
from mpr_ros.methods import METHODS, get_method


@dataclass(frozen=True)
class StudyConfig:
    """Everything that decides a study's results (the number of workers does not).

    The defaults are Push's; ``StudyConfig.for_env("keep")`` starts from Keep's (the study_defaults of its
    EnvDescription, mpr_ros.envs).
    """

    env: str = "push"
    """Environment: a registered env (mpr_ros.envs.env_names())."""
    methods: tuple[str, ...] = ("dqn", "dqn+mpr-nors", "dqn+mpr-rs", "dpiqn", "dqn+triplet")
    """Methods to run, by their paper names."""
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    """One run per method and seed (paper: 5 seeds)."""
    train_opponents: tuple = push.TRAIN_THRESHOLDS
    """Training set (paper): defender thresholds d (Push), puller triples (angle, distance, force) (Keep),
    pool shooter ids (Football)."""
    test_opponent: float | tuple[float, float, float] | int | None = push.TEST_THRESHOLD
    """The unseen test opponent (paper): its d (Push); on Keep None, a new random opponent per test episode
    from the paper's ranges, or one fixed triple; on Football None, the test shooters in turn, or one id."""
    unseen_opponents: tuple = ()
    """Keep: the unseen opponents of the representation picture besides the training ones (paper).
    Football: the test shooters."""
    total_steps: int = 50_000
    """Env steps of training per run (ego transitions)."""
    num_envs: int = 8
    """Episodes collected per iteration, one per env (Keep: PPO's collection, 64 in the paper)."""
    test_every: int = 1000
    """Env steps between tests (paper)."""
    test_episodes: int = 10
    """Episodes per test against the test opponent, greedy ego."""
    moving_average: int = 20
    """Tests averaged into one point of the curve (paper)."""
    num_sample: int = 200
    """Episodes per training opponent when estimating the joint-action tables (paper)."""
    resample_every: int = 10_000
    """MPR-RS: env steps between re-estimates of d2."""
    mds_episodes: int = 10
    """Episodes per opponent whose last 10 representations go into the MDS picture."""
    normalize_d2: bool = False
    """Divide d2 by its largest entry before fitting phi (not in the paper; README, "Push results")."""
    defender_start: str = "target"
    """Push: where the defender starts, PushConfig.defender_start ("uniform": MPE's spawn, the ablation)."""
    num_projections: int = 100
    """Keep: random projections of the sliced Wasserstein estimate of d2."""
    pool: str = ""
    """Football: the shooter pool folder ('' = the pool shipped in the package)."""
    dqn: DQNConfig = field(default_factory=DQNConfig)
    """DQN and phi hyperparameters (Push)."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """PPO and phi hyperparameters (Keep)."""

    @classmethod
    def for_env(cls, env: str, **settings) -> StudyConfig:
        """A config with the defaults of ``env``, then ``settings``."""
        base = env_spec(env).study_defaults
        return cls(**{**base, "env": env, **settings})

    def validate(self) -> None:
        description = env_spec(self.env)
        if not self.methods:
            raise ValueError("no methods given")
        for m in self.methods:
            if get_method(m).learner != description.learner:
                raise ValueError(f"method {m!r} does not run on {self.env} (it takes "
                                 f"{description.learner} methods)")
        if len(set(self.methods)) != len(self.methods) or len(set(self.seeds)) != len(self.seeds):
            raise ValueError("methods and seeds must not repeat")
        if not self.seeds or any(s < 0 for s in self.seeds):
            raise ValueError(f"seeds must be non-negative integers, got {self.seeds}")
        if len(self.train_opponents) < 2:
            raise ValueError("the training set needs at least 2 opponents for d2 to mean anything")
        description.validate_study(self)
        positive = {"num_envs": self.num_envs, "test_every": self.test_every,
                    "test_episodes": self.test_episodes, "moving_average": self.moving_average,
                    "num_sample": self.num_sample, "resample_every": self.resample_every,
                    "mds_episodes": self.mds_episodes, "num_projections": self.num_projections}
        for name, value in positive.items():
            if value < 1:
                raise ValueError(f"{name} must be >= 1, got {value}")
        if self.total_steps < self.test_every:
            raise ValueError(f"total_steps ({self.total_steps}) must be at least test_every "
                             f"({self.test_every}) so that the run is tested at least once")

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.update(dqn=self.dqn.to_dict(), ppo=self.ppo.to_dict())
        return json.loads(json.dumps(d))

    @classmethod
    def from_dict(cls, d: dict) -> StudyConfig:
        d = dict(d)
        d["dqn"] = DQNConfig.from_dict(d.get("dqn", {}))
        if "ppo" in d:
            d["ppo"] = PPOConfig.from_dict(d["ppo"])
        else:  # the env's default (Football's is Appendix D's), PPOConfig() for an env not registered here
            try:
                d["ppo"] = env_spec(d.get("env", "push")).study_defaults.get("ppo", PPOConfig())
            except ValueError:
                d["ppo"] = PPOConfig()
        for key in ("methods", "seeds"):
            if key in d:
                d[key] = tuple(d[key])
        for key in ("train_opponents", "unseen_opponents"):
            if key in d:  # JSON lists back to tuples; Keep's triples too
                d[key] = tuple(tuple(x) if isinstance(x, list) else x for x in d[key])
        if isinstance(d.get("test_opponent"), list):
            d["test_opponent"] = tuple(d["test_opponent"])
        return cls(**d)


def preset_names() -> tuple[str, ...]:
    """The study's --preset choices: every registered env's (demo and paper for the three)."""
    return tuple(sorted({p for name in env_names() for p in env_spec(name).study_presets}))


# --- rollouts -------------------------------------------------------------------------------

@dataclass
class Rollout:
    """Episodes played in a batch of envs, with phi's representations when the ego has phi."""

    episodes: EpisodeBatch
    returns: np.ndarray
    z: np.ndarray | None
    """(N, T+1, D) representation after each observation."""


def rollout(env: push.PushBatch, learner: DQN | None, d: np.ndarray, labels: np.ndarray,
            epsilon: float, rng: np.random.Generator) -> Rollout:
    """Play one episode in each env; learner None plays a uniformly random ego (the sampling policy)."""
    n, horizon = env.num_envs, env.config.episode_length
    obs, opp_obs = env.reset()
    obs_hist = np.empty((n, horizon + 1, obs.shape[1]), np.float32)
    actions = np.empty((n, horizon), np.int64)
    opp_actions = np.empty((n, horizon), np.int64)
    rewards = np.empty((n, horizon), np.float32)
    z_hist = None
    state = None
    obs_hist[:, 0] = obs
    for t in range(horizon + 1):
        z = None
        if learner is not None:
            z, state = learner.encode_step(obs, state)
            if z is not None:
                if z_hist is None:
                    z_hist = np.empty((n, horizon + 1, z.shape[1]), np.float32)
                z_hist[:, t] = z.numpy()
        if t == horizon:
            break
        if learner is None:
            actions[:, t] = rng.integers(0, push.NUM_ACTIONS, n)
        else:
            actions[:, t] = learner.act(obs, z, epsilon, rng)
        opp_actions[:, t] = push.defender_action(opp_obs, d)
        obs, opp_obs, rewards[:, t], _ = env.step(actions[:, t], opp_actions[:, t])
        obs_hist[:, t + 1] = obs
    batch = EpisodeBatch(obs_hist, actions, opp_actions, rewards, labels)
    return Rollout(batch, rewards.sum(axis=1), z_hist)


def estimate_tables(env: push.PushBatch, learner: DQN | None, train_d: np.ndarray,
                    num_sample: int, epsilon: float, rng: np.random.Generator) -> np.ndarray:
    """Joint-action tables (K, A, A_o) from num_sample episodes per training opponent.

    ``env`` holds K * num_sample envs; env k * num_sample + i plays opponent k.
    """
    labels = np.repeat(np.arange(len(train_d)), num_sample)
    out = rollout(env, learner, train_d[labels], labels, epsilon, rng).episodes
    return np.stack([
        joint_action_table(out.actions[labels == k], out.opponent_actions[labels == k],
                           push.NUM_ACTIONS, push.NUM_ACTIONS)
        for k in range(len(train_d))])


def policy_distance(tables: np.ndarray, normalize: bool) -> np.ndarray:
    """d2 by symmetric KL; scaled so that its largest entry is 1 when normalize is set."""
    d2 = kl_d2_matrix(tables)
    return d2 / d2.max() if normalize and d2.max() > 0 else d2


# --- one run --------------------------------------------------------------------------------

def run_dir(out: Path, method: str, seed: int) -> Path:
    return out / "runs" / method / f"seed_{seed}"


def train_run(cfg: StudyConfig, method_name: str, seed: int, out: Path, progress=None) -> dict:
    """Algorithm 1 for one method and seed; writes the run's folder and returns its result. The env's
    description names the code path (its train_run: train_push_run here, mpr_ros.study_keep's,
    mpr_ros.study_football's)."""
    return env_spec(cfg.env).resolve_train_run()(cfg, method_name, seed, out, progress)


def train_push_run(cfg: StudyConfig, method_name: str, seed: int, out: Path, progress=None) -> dict:
    """Push's Algorithm 1 (DQN) for one method and seed; writes the run's folder and returns its result."""
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    method = get_method(method_name)
    seeds = np.random.SeedSequence(seed).spawn(5)
    rng = np.random.default_rng(seeds[0])
    env_config = push.PushConfig(defender_start=cfg.defender_start)
    train_env = push.PushBatch(cfg.num_envs, env_config, seed=int(seeds[1].generate_state(1)[0]))
    test_env = push.PushBatch(cfg.test_episodes, env_config, seed=int(seeds[2].generate_state(1)[0]))
    k = len(cfg.train_opponents)
    sample_env = push.PushBatch(k * cfg.num_sample, env_config, seed=int(seeds[3].generate_state(1)[0]))
    sample_rng = np.random.default_rng(seeds[4])
    train_d = np.asarray(cfg.train_opponents)
    learner = DQN(push.OBS_DIM, push.NUM_ACTIONS, push.NUM_ACTIONS, method, cfg.dqn)
    buffer = EpisodeBuffer(cfg.dqn.buffer_episodes, train_env.config.episode_length, push.OBS_DIM)
    folder = run_dir(out, method_name, seed)
    folder.mkdir(parents=True, exist_ok=True)

    # Lines 2-8: the initial tables, with a uniformly random ego (every method logs them; MPR uses d2).
    tables = estimate_tables(sample_env, None, train_d, cfg.num_sample, 1.0, sample_rng)
    initial_tables, d2 = tables, policy_distance(tables, cfg.normalize_d2)
    d2_history = [(0, d2)]

    exploration_steps = cfg.dqn.exploration_fraction * cfg.total_steps
    steps_per_iteration = cfg.num_envs * train_env.config.episode_length
    test_returns, rows, logs = [], [], {}
    step = next_test = next_resample = next_target = 0
    next_test += cfg.test_every
    next_resample += cfg.resample_every
    next_target += cfg.dqn.target_network_frequency
    update_credit = 0.0
    start = time.time()
    while step < cfg.total_steps:
        epsilon = linear_schedule(cfg.dqn.start_e, cfg.dqn.end_e, exploration_steps, step)
        labels = rng.integers(0, k, cfg.num_envs)
        played = rollout(train_env, learner, train_d[labels], labels, epsilon, rng)
        buffer.add(played.episodes)
        step += steps_per_iteration
        if step >= cfg.dqn.learning_starts:
            update_credit += steps_per_iteration / cfg.dqn.train_frequency
            while update_credit >= 1:
                logs = learner.update(buffer, d2, rng)
                update_credit -= 1
        while step >= next_target:
            learner.sync_target()
            next_target += cfg.dqn.target_network_frequency
        if method.resample and step >= next_resample:
            tables = estimate_tables(sample_env, learner, train_d, cfg.num_sample, epsilon, sample_rng)
            d2 = policy_distance(tables, cfg.normalize_d2)
            d2_history.append((step, d2))
            next_resample += cfg.resample_every
        while step >= next_test:
            test = rollout(test_env, learner, np.full(cfg.test_episodes, cfg.test_opponent),
                           np.full(cfg.test_episodes, -1), 0.0, rng)
            test_returns.append(float(test.returns.mean()))
            rows.append({"step": next_test, "test_return": test_returns[-1],
                         "test_return_ma": float(np.mean(test_returns[-cfg.moving_average:])),
                         "epsilon": epsilon, "wall_s": round(time.time() - start, 2), **logs})
            next_test += cfg.test_every
        if progress is not None:
            progress.put(steps_per_iteration)

    # Representations for the MDS picture: the last 10 steps of episodes against each training
    # opponent from the final buffer, and of test episodes against the test opponent.
    analysis = {"initial_tables": initial_tables, "d2_steps": np.array([s for s, _ in d2_history]),
                "d2": np.stack([m for _, m in d2_history])}
    reference = None
    if learner.phi is not None:
        z_train, z_labels = training_representations(learner, buffer, k, cfg.mds_episodes)
        test = rollout(push.PushBatch(cfg.mds_episodes, env_config, seed=seed), learner,
                       np.full(cfg.mds_episodes, cfg.test_opponent), np.full(cfg.mds_episodes, -1), 0.0, rng)
        analysis.update(z_train=z_train, z_train_labels=z_labels, z_test=test.z[:, -10:])
        reference = [z_train[z_labels == i].reshape(-1, z_train.shape[-1]).mean(0).tolist()
                     for i in range(k)]
    save_checkpoint(folder / "checkpoint.safetensors", learner.state_dict(), {
        "env": cfg.env, "method": method_name, "seed": seed, "dqn": cfg.dqn.to_dict(),
        "obs_labels": list(push.EGO_OBS_LABELS), "opponents": [push.Defender(d).label for d in train_d],
        "d2": d2.tolist(), "reference_representations": reference,
        "spec": spec_dict(env_spec(cfg.env), [push.Defender(d).label for d in train_d])})
    atomic_write(folder / "analysis.npz", lambda tmp: save_npz(tmp, analysis))
    write_csv(folder / "metrics.csv", rows)
    result = {"method": method_name, "seed": seed, "final_test_return": rows[-1]["test_return_ma"],
              "wall_s": round(time.time() - start, 1), "steps": step}
    atomic_write(folder / "result.json", lambda tmp: Path(tmp).write_text(json.dumps(result, indent=2)))
    return result


@torch.no_grad()
def training_representations(learner: DQN, buffer: EpisodeBuffer, k: int, per_opponent: int
                             ) -> tuple[np.ndarray, np.ndarray]:
    """phi over the most recent buffered episodes of each training opponent: last 10 steps each."""
    recent = buffer.recent_indices()
    picks = []
    for label in range(k):
        of_label = recent[buffer.labels[recent] == label]
        picks.extend(of_label[-per_opponent:])
    picks = np.asarray(picks)
    z, _ = learner.phi(torch.as_tensor(buffer.obs[picks]))
    return z[:, -10:].numpy(), buffer.labels[picks]


def save_npz(path, arrays: dict) -> None:
    # through a file object: np.savez would append ".npz" to a temporary file's name
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def write_csv(path: Path, rows: list[dict]) -> None:
    fields = list(dict.fromkeys(k for r in rows for k in r))

    def write(tmp):
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=fields)
            w.writeheader()
            w.writerows(rows)
    atomic_write(path, write)


# --- the study ------------------------------------------------------------------------------

def prepare_folder(out: Path, cfg: StudyConfig) -> None:
    """Create the results folder, or check that it holds this same study (then runs resume)."""
    config_file = out / "config.json"
    if config_file.exists():
        try:
            held = json.loads(config_file.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{config_file} is not valid JSON ({e}); refusing to write into {out}") from e
        try:
            # through the dataclass, so settings added since the folder was written take their defaults
            held = StudyConfig.from_dict(held).to_dict()
        except TypeError as e:
            raise ValueError(f"{config_file} is not a study config ({e}); "
                             f"refusing to write into {out}") from e
        wanted = cfg.to_dict()
        if held != wanted:
            diff = sorted(k for k in set(held) | set(wanted) if held.get(k) != wanted.get(k))
            raise ValueError(f"results folder {out} holds another study (differs in: {', '.join(diff)}); "
                             f"choose another --out or remove it")
    elif out.exists() and any(out.iterdir()):
        raise ValueError(f"results folder {out} is not empty and holds no study config.json; "
                         f"choose another --out")
    else:
        out.mkdir(parents=True, exist_ok=True)
        atomic_write(config_file, lambda tmp: Path(tmp).write_text(json.dumps(cfg.to_dict(), indent=2)))


def run_study(cfg: StudyConfig, out: Path, workers: int = 2, quiet: bool = False) -> list[dict]:
    """Run every (method, seed) not yet done in ``out``, then write the summary and plots."""
    from tqdm import tqdm

    cfg.validate()
    out = Path(out)
    prepare_folder(out, cfg)
    # seed by seed: a study stopped early has every method at the same number of seeds
    todo = [(m, s) for s in cfg.seeds for m in cfg.methods
            if not (run_dir(out, m, s) / "result.json").exists()]
    failures = []
    started = time.time()
    if todo:
        ctx = mp.get_context("spawn")
        queue = ctx.Manager().Queue()
        per_iteration = cfg.num_envs * env_spec(cfg.env).episode_length
        total = len(todo) * math.ceil(cfg.total_steps / per_iteration) * per_iteration
        with ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=ctx) as pool, \
                tqdm(total=total, unit="step", unit_scale=True, disable=quiet,
                     desc=f"{len(todo)} runs") as bar:
            # the env's own function, so a worker imports the module that defines (and registers) it
            run = env_spec(cfg.env).resolve_train_run()
            futures = {pool.submit(run, cfg, m, s, out, queue): (m, s) for m, s in todo}
            pending = set(futures)
            while pending:
                while not queue.empty():
                    bar.update(queue.get())
                finished = [f for f in pending if f.done()]
                for f in finished:
                    pending.discard(f)
                    m, s = futures[f]
                    try:
                        r = f.result()
                        bar.write(f"{m} seed {s}: final test return {r['final_test_return']:.2f} "
                                  f"({r['wall_s']:.0f} s)")
                    except Exception as e:  # one failed run must not lose the others
                        failures.append((m, s, e))
                        bar.write(f"{m} seed {s} FAILED: {e!r}")
                time.sleep(0.2)
            while not queue.empty():
                bar.update(queue.get())
    if todo:
        log_invocation(out, started, len(todo) - len(failures), workers)
    results = summarize(out, cfg)
    if failures:
        raise RuntimeError(f"{len(failures)} run(s) failed: " +
                           "; ".join(f"{m} seed {s}: {e!r}" for m, s, e in failures))
    return results


def log_invocation(out: Path, started: float, runs: int, workers: int) -> None:
    """Append this invocation's wall time to timing.csv (a resumed study has several rows)."""
    path = out / "timing.csv"
    new = not path.exists()
    with open(path, "a", newline="") as f:
        w = csv.writer(f)
        if new:
            w.writerow(["started_utc", "wall_s", "runs_finished", "workers"])
        w.writerow([time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(started)),
                    round(time.time() - started, 1), runs, workers])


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
        atomic_write(out / "mds_distances.json",
                     lambda tmp: Path(tmp).write_text(json.dumps(distances, indent=2)))
    return rows


# --- command line ---------------------------------------------------------------------------

def _csv_of(kind, what, error=argparse.ArgumentTypeError):
    def parse(text: str):
        try:
            return tuple(kind(x) for x in text.split(",") if x.strip())
        except ValueError:
            raise error(f"expected a comma-separated list of {what}, got {text!r}") from None
    return parse


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mpr_ros.study", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=preset_names(), default="paper",
                   help="starting point for every setting below (default: paper)")
    p.add_argument("--out", type=Path, required=True, help="results folder")
    p.add_argument("--env", help=f"environment ({', '.join(env_names())})")
    p.add_argument("--methods", type=_csv_of(str, "method names"),
                   help=f"comma-separated methods: {', '.join(METHODS)}")
    p.add_argument("--seeds", type=_csv_of(int, "integer seeds"), help="comma-separated seeds, e.g. 0,1,2")
    p.add_argument("--train-opponents",
                   help="training opponents: Push, comma-separated defender thresholds d (0.1,0.3); Keep, "
                        "puller triples '(angle,distance,force),...' or 'angle,distance,force;...'; "
                        "Football, shooter ids (0,0,1,2)")
    p.add_argument("--test-opponent",
                   help="test opponent: Push, a defender threshold d; Keep, 'random' (a new one per "
                        "episode, the paper's ranges) or one triple; Football, 'test' (pi_3..pi_9 in turn) "
                        "or one shooter id")
    p.add_argument("--pool", help="Football: the shooter pool folder (default: the shipped pool)")
    p.add_argument("--total-steps", type=int, help="env steps of training per run")
    p.add_argument("--num-envs", type=int, help="episodes collected per iteration")
    p.add_argument("--test-every", type=int, help="env steps between tests")
    p.add_argument("--normalize-d2", action="store_true", default=None,
                   help="scale d2 so that its largest entry is 1 (not in the paper)")
    p.add_argument("--defender-start", choices=push.DEFENDER_STARTS,
                   help="Push: where the defender starts (default target; uniform is MPE's spawn)")
    p.add_argument("--workers", type=int, default=2,
                   help="runs in parallel (default 2; no effect on results)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def config_from_args(args: argparse.Namespace) -> StudyConfig:
    env = args.env or "push"
    description = env_spec(env)
    if args.preset not in description.study_presets:
        raise ValueError(f"env {env!r} has no preset {args.preset!r}; expected one of "
                         f"{', '.join(description.study_presets)}")
    settings = dict(description.study_presets[args.preset])
    for key in ("methods", "seeds", "total_steps", "num_envs", "test_every", "normalize_d2",
                "defender_start"):
        value = getattr(args, key)
        if value is not None:
            settings[key] = value
    settings.update(description.study_opponents_from_args(args.train_opponents, args.test_opponent))
    if args.pool is not None:
        if not description.takes_pool:
            raise ValueError("--pool is for --env football")
        settings["pool"] = str(Path(args.pool).absolute())
    cfg = StudyConfig.for_env(env, **settings)
    cfg.validate()
    return cfg


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.workers < 1:
        parser.error(f"--workers must be >= 1, got {args.workers}")
    try:
        cfg = config_from_args(args)
        results = run_study(cfg, args.out, args.workers, args.quiet)
    except ValueError as e:
        parser.error(str(e))
    except RuntimeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    for r in results:
        print(f"{r['method']:>14}: final test return {r['final_test_return_mean']:.2f} "
              f"+- {r['final_test_return_std']:.2f} over {r['seeds']} seed(s)")
    print(f"results in {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
