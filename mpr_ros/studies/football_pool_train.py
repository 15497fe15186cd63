"""Pre-training of 1v1 Football's shooter pool (paper, Appendix D): each shooter against its own goalkeeper.

The shooters are Football's opponents (mpr_ros.envs.football_shooters); pair i (seed i) trains shooter pi_i
and a goalkeeper at the same time, and the goalkeepers have nothing to do with the study's ego. The command
is mpr_ros.studies.football_pool.

Training (recurrent PPO, CleanRL's ppo_atari_lstm done on whole episodes): each iteration plays
``episodes_per_collection`` episodes, then the shooter makes ``epochs`` passes over them in minibatches of
whole episodes, re-running the LSTM from each episode's start; its goalkeeper is the study's PPO
(mpr_ros.learners.ppo, method ``ppo``, discrete) with Appendix D's updates. Both are zero-sum: the
shooter's reward is the negative of the goalkeeper's.

Files: ``shooter_<i>.safetensors`` and ``goalkeeper_<i>.safetensors`` (safetensors with JSON metadata:
no pickle), ``history_<i>.json`` and ``pool.json`` (the command, the config and each pair's training
summary). Training resumes: a pair whose shooter file exists is skipped.
"""
from __future__ import annotations

import dataclasses
import json
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from mpr_ros.checkpoint import CheckpointError, atomic_write, load_checkpoint, save_checkpoint
from mpr_ros.envs import football
from mpr_ros.envs.builtin import football_ppo_config
from mpr_ros.envs.football_shooters import (SHIPPED_POOL, SHOOTER_KIND, TEST_SHOOTERS, TRAIN_SHOOTERS,
                                            ShooterNet, shooter_path)
from mpr_ros.learners.ppo import PPO, Collection, PPOConfig, gae
from mpr_ros.methods import get_method


@dataclass(frozen=True)
class PoolConfig:
    """Hyperparameters of the pool's pre-training (not in the paper unless said)."""

    iterations: int = 40
    """Collections per pair (not in the paper: chosen from the engine's steps per second)."""
    episodes_per_collection: int = 16
    """Episodes per collection (Appendix D's collection)."""
    learning_rate: float = 1e-3
    """Adam step size of the shooter (larger than Appendix D's 3e-4, so that the shooters move away from
    uniformly random and from each other)."""
    gamma: float = 0.99
    gae_lambda: float = 0.95
    epochs: int = 8
    """Passes of the shooter over each collection."""
    minibatch_episodes: int = 4
    """Whole episodes per shooter minibatch: 4 minibatches per pass."""
    clip_coef: float = 0.2
    entropy_coef: float = 0.0
    """No entropy bonus: each shooter settles on a style of its own instead of staying near uniform."""
    value_coef: float = 0.5
    max_grad_norm: float = 0.5
    rnn_hidden: int = 64
    """The shooter's LSTM (paper)."""
    fc_hidden: int = 32
    """The shooter's tanh layer (paper)."""
    goalkeeper: PPOConfig = field(default_factory=football_ppo_config)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["goalkeeper"] = self.goalkeeper.to_dict()
        return json.loads(json.dumps(d))

    @classmethod
    def from_dict(cls, d: dict) -> PoolConfig:
        d = dict(d)
        d["goalkeeper"] = PPOConfig.from_dict(d.get("goalkeeper", {}))
        return cls(**d)


def goalkeeper_path(pool: Path, index: int) -> Path:
    return Path(pool) / f"goalkeeper_{index}.safetensors"


# --- pre-training one pair ---------------------------------------------------------------------

def play_pair(match: football.FootballMatch, shooter: ShooterNet, keeper: PPO, episodes: int,
              rng: np.random.Generator):
    """Episodes of the pair, both sampling from their policies. Returns arrays per episode: shooter
    (obs, actions, logprobs, values), keeper Collection, outcomes."""
    T = match.config.episode_steps
    s_obs = np.empty((episodes, T + 1, football.OBS_DIM), np.float32)
    k_obs = np.empty_like(s_obs)
    s_act = np.empty((episodes, T), np.int64)
    s_logp = np.empty((episodes, T), np.float32)
    s_val = np.empty((episodes, T + 1), np.float32)
    k_act = np.empty((episodes, T), np.int64)
    k_logp = np.empty((episodes, T), np.float32)
    k_val = np.empty((episodes, T + 1), np.float32)
    rewards = np.empty((episodes, T), np.float32)
    outcomes = {o: 0 for o in football.OUTCOMES}
    for e in range(episodes):
        so, ko = match.reset(seed=int(rng.integers(2**31)))
        state = None
        for t in range(T + 1):
            s_obs[e, t], k_obs[e, t] = so, ko
            with torch.no_grad():
                logits, value, state = shooter(torch.as_tensor(so).view(1, 1, -1), state)
            s_val[e, t] = float(value)
            if t == T:
                k_val[e, t] = keeper.bootstrap_value(ko[None], None)[0]
                break
            dist = torch.distributions.Categorical(logits=logits.view(-1))
            a = dist.sample()
            s_act[e, t], s_logp[e, t] = int(a), float(dist.log_prob(a))
            b, _, k_logp[e, t], k_val[e, t] = (x[0] for x in keeper.act(ko[None], None))
            k_act[e, t] = b
            so, ko, rewards[e, t], outcome, _ = match.step(s_act[e, t], int(b))
            if outcome is not None:
                outcomes[outcome] += 1
    keeper_collection = Collection(k_obs, None, k_act, k_logp, k_val, rewards)
    return (s_obs, s_act, s_logp, s_val), keeper_collection, -rewards, outcomes


def update_shooter(net: ShooterNet, optimizer, batch, rewards: np.ndarray, cfg: PoolConfig,
                   rng: np.random.Generator) -> dict:
    obs, actions, old_logp, values = batch
    adv = gae(rewards, values, cfg.gamma, cfg.gae_lambda)
    returns = torch.as_tensor(adv + values[:, :-1])
    obs_t, act_t, old_t, adv_t = (torch.as_tensor(x) for x in (obs[:, :-1], actions, old_logp, adv))
    n = len(obs)
    for _ in range(cfg.epochs):
        for mb in np.array_split(rng.permutation(n), max(1, n // cfg.minibatch_episodes)):
            logits, v, _ = net(obs_t[mb])
            dist = torch.distributions.Categorical(logits=logits)
            log_ratio = dist.log_prob(act_t[mb]) - old_t[mb]
            ratio = log_ratio.exp()
            a = adv_t[mb]
            a = (a - a.mean()) / (a.std() + 1e-8)
            pg = torch.max(-a * ratio, -a * ratio.clamp(1 - cfg.clip_coef, 1 + cfg.clip_coef)).mean()
            v_loss = ((v - returns[mb]) ** 2).mean()
            loss = pg + cfg.value_coef * v_loss - cfg.entropy_coef * dist.entropy().mean()
            optimizer.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(net.parameters(), cfg.max_grad_norm)
            optimizer.step()
    return {"shooter_entropy": float(dist.entropy().mean().detach())}


def train_pair(index: int, cfg: PoolConfig, out: Path) -> dict:
    """Pre-train pair <index> (seed = index); write its shooter and goalkeeper files; return its summary."""
    torch.set_num_threads(1)
    torch.manual_seed(index)
    rng = np.random.default_rng(index)
    match = football.FootballMatch(seed=index)
    shooter = ShooterNet(cfg.rnn_hidden, cfg.fc_hidden)
    optimizer = torch.optim.Adam(shooter.parameters(), lr=cfg.learning_rate)
    keeper = PPO(football.OBS_DIM, len(football.GOALKEEPER_ACTIONS), len(football.SHOOTER_ACTIONS), None,
                 get_method("ppo"), cfg.goalkeeper)
    start = time.time()
    history = []
    for it in range(cfg.iterations):
        batch, keeper_collection, shooter_rewards, outcomes = play_pair(match, shooter, keeper,
                                                                        cfg.episodes_per_collection, rng)
        logs = update_shooter(shooter, optimizer, batch, shooter_rewards, cfg, rng)
        keeper.update(keeper_collection, rng)
        rounds = sum(outcomes.values())
        history.append({"iteration": it, "goal_rate": outcomes["goal"] / max(rounds, 1),
                        "rounds": rounds, **{f"rounds_{k}": v for k, v in outcomes.items()}, **logs,
                        "wall_s": round(time.time() - start, 1)})
    match.close()
    steps = cfg.iterations * cfg.episodes_per_collection * football.FootballConfig().episode_steps
    last = history[-5:]
    summary = {"index": index, "seed": index, "steps": steps, "wall_s": round(time.time() - start, 1),
               "final_goal_rate": float(np.mean([h["goal_rate"] for h in last])),
               "final_shooter_entropy": float(np.mean([h["shooter_entropy"] for h in last]))}
    meta = {"kind": SHOOTER_KIND, "index": index, "seed": index, "rnn": "lstm",
            "rnn_hidden": cfg.rnn_hidden, "fc_hidden": cfg.fc_hidden,
            "obs_labels": list(football.OBS_LABELS), "action_labels": list(football.SHOOTER_ACTION_LABELS),
            "pool_config": cfg.to_dict(), "summary": summary}
    out.mkdir(parents=True, exist_ok=True)
    save_checkpoint(goalkeeper_path(out, index), keeper.state_dict(),
                    {"kind": "football_pool_goalkeeper", "index": index, "seed": index,
                     "ppo": cfg.goalkeeper.to_dict(),
                     "action_labels": list(football.GOALKEEPER_ACTION_LABELS)})
    # the shooter last: its file marks the pair done (resume)
    save_checkpoint(shooter_path(out, index), shooter.state_dict(), meta)
    with open(out / f"history_{index}.json", "w") as f:
        json.dump(history, f)
    return summary


def load_goalkeeper(index: int, pool: Path = SHIPPED_POOL) -> PPO:
    path = goalkeeper_path(pool, index)
    tensors, meta = load_checkpoint(path)
    if meta.get("kind") != "football_pool_goalkeeper":
        raise CheckpointError(f"{path} is not a pool goalkeeper (kind {meta.get('kind')!r})")
    keeper = PPO(football.OBS_DIM, len(football.GOALKEEPER_ACTIONS), len(football.SHOOTER_ACTIONS), None,
                 get_method("ppo"), PPOConfig.from_dict(meta["ppo"]))
    keeper.load_state_dict(tensors)
    return keeper


def train_pool(out: Path, cfg: PoolConfig, pairs: tuple[int, ...], workers: int, argv: list[str]) -> list:
    """Train the missing pairs in ``workers`` processes; write pool.json after each one finishes."""
    out.mkdir(parents=True, exist_ok=True)
    manifest_path = out / "pool.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.is_file() else {}
    if manifest and manifest.get("config") != cfg.to_dict():
        raise SystemExit(f"{out} holds a pool trained with another config (pool.json); use a new --out")
    manifest.update(command="python -m mpr_ros.studies.football_pool " + " ".join(argv), config=cfg.to_dict(),
                    train_shooters=list(TRAIN_SHOOTERS), test_shooters=list(TEST_SHOOTERS))
    summaries = {int(k): v for k, v in manifest.get("pairs", {}).items()}
    todo = [i for i in pairs if not shooter_path(out, i).is_file()]
    print(f"pool {out}: {len(pairs) - len(todo)} of {len(pairs)} pairs done, training {todo}", flush=True)

    def record(summary: dict) -> None:
        summaries[summary["index"]] = summary
        manifest["pairs"] = {str(k): summaries[k] for k in sorted(summaries)}
        atomic_write(manifest_path, lambda tmp: Path(tmp).write_text(json.dumps(manifest, indent=2)))
        print(f"pair {summary['index']}: goal rate {summary['final_goal_rate']:.2f} over the last 5 "
              f"collections, {summary['wall_s']:.0f} s", flush=True)

    atomic_write(manifest_path, lambda tmp: Path(tmp).write_text(json.dumps(manifest, indent=2)))
    if workers <= 1:
        for i in todo:
            record(train_pair(i, cfg, out))
    else:
        with ProcessPoolExecutor(workers) as pool:
            for fut in as_completed([pool.submit(train_pair, i, cfg, out) for i in todo]):
                record(fut.result())
    return [summaries[i] for i in sorted(summaries)]
