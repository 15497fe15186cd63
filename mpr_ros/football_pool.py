"""The shooter pool of 1v1 Football (paper, Section "1v1 Football" and Appendix D).

Ten shooter policies pi_0 .. pi_9, each pre-trained with PPO against its own goalkeeper trained at the
same time (pair i: seed i); the goalkeepers have nothing to do with the study's ego. The study trains
against {pi_0, pi_0, pi_1, pi_2} and tests against pi_3 .. pi_9.

    python -m mpr_ros.football_pool train --out mpr_ros/data/football_pool     # the shipped pool
    python -m mpr_ros.football_pool report --pool mpr_ros/data/football_pool --out results/football_pool

Shooter network: an LSTM of 64 (the paper's main text says "LSTM policies"), a fully connected layer of
32 with tanh, and two heads on it: the 11 action logits and the value (CleanRL's recurrent PPO shares the
trunk the same way). It acts on its own observation, sampling from its policy: the pool's policies are
stochastic, as the paper's were.

Training (recurrent PPO, CleanRL's ppo_atari_lstm done on whole episodes): each iteration plays
``episodes_per_collection`` episodes, then the shooter makes ``epochs`` passes over them in minibatches of
whole episodes, re-running the LSTM from each episode's start; its goalkeeper is the study's PPO
(mpr_ros.learners.ppo, method ``ppo``, discrete) with Appendix D's updates. Both are zero-sum: the
shooter's reward is the negative of the goalkeeper's.

Files: ``shooter_<i>.safetensors`` and ``goalkeeper_<i>.safetensors`` (safetensors with JSON metadata:
no pickle), ``pool.json`` (the command, the config and each pair's training summary). Training resumes:
a pair whose shooter file exists is skipped.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from mpr_ros.checkpoint import CheckpointError, atomic_write, load_checkpoint, save_checkpoint
from mpr_ros.envs import football
from mpr_ros.learners.ppo import PPO, Collection, PPOConfig, gae
from mpr_ros.methods import get_method

POOL_SIZE = 10
TRAIN_SHOOTERS = (0, 0, 1, 2)
"""The study's training set (paper): pi_0 twice on purpose, similar policies."""
TEST_SHOOTERS = (3, 4, 5, 6, 7, 8, 9)
SHIPPED_POOL = Path(__file__).resolve().parent / "data" / "football_pool"
SHOOTER_KIND = "football_shooter"


def football_ppo_config(**settings) -> PPOConfig:
    """Appendix D's PPO: 10 updates with batch 64 and 6 encoder updates with batch 10 per 16 episodes."""
    base = dict(update_iterations=10, minibatch_size=64, encoder_updates=6, encoder_batch_size=10,
                buffer_episodes=320, entropy_coef=0.01)
    return PPOConfig(**{**base, **settings})


@dataclass(frozen=True)
class PoolConfig:
    """Hyperparameters of the pool's pre-training (not in the paper unless said)."""

    iterations: int = 40
    """Collections per pair (README, "Football": chosen from the measured steps/s)."""
    episodes_per_collection: int = 16
    """Episodes per collection (Appendix D's collection)."""
    learning_rate: float = 1e-3
    """Adam step size of the shooter. The first pool used Appendix D's 3e-4 with 4 epochs and entropy 0.01
    (`--learning-rate 3e-4 --epochs 4 --entropy-coef 0.01`); its shooters stayed close to uniformly random and
    close to each other (README, "The shooter pool")."""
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


class ShooterNet(nn.Module):
    """LSTM(64) -> fully connected 32 tanh -> 11 action logits and a value."""

    def __init__(self, rnn_hidden: int = 64, fc_hidden: int = 32):
        super().__init__()
        self.lstm = nn.LSTM(football.OBS_DIM, rnn_hidden, batch_first=True)
        self.fc = nn.Linear(rnn_hidden, fc_hidden)
        self.logits = nn.Linear(fc_hidden, len(football.SHOOTER_ACTIONS))
        self.value = nn.Linear(fc_hidden, 1)
        nn.init.orthogonal_(self.logits.weight, 0.01)
        nn.init.zeros_(self.logits.bias)

    def forward(self, obs: torch.Tensor, state=None):
        """obs (B, T, 14) -> logits (B, T, 11), values (B, T), LSTM state."""
        out, state = self.lstm(obs, state)
        h = torch.tanh(self.fc(out))
        return self.logits(h), self.value(h).squeeze(-1), state


class Shooter:
    """A pool shooter acting in episodes: keeps its LSTM state and samples from its policy."""

    def __init__(self, net: ShooterNet, label: str, seed: int | None = None):
        self.net = net.eval()
        self.label = label
        self.rng = np.random.default_rng(seed)
        self.state = None

    def reset(self) -> None:
        self.state = None

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> int:
        logits, _, self.state = self.net(torch.as_tensor(obs, dtype=torch.float32).view(1, 1, -1), self.state)
        p = torch.softmax(logits.view(-1), 0).double().numpy()
        return int(self.rng.choice(len(p), p=p / p.sum()))


def shooter_path(pool: Path, index: int) -> Path:
    return Path(pool) / f"shooter_{index}.safetensors"


def goalkeeper_path(pool: Path, index: int) -> Path:
    return Path(pool) / f"goalkeeper_{index}.safetensors"


def load_shooter(index: int, pool: Path = SHIPPED_POOL, seed: int | None = None) -> Shooter:
    """Shooter pi_<index> of the pool folder. Raises ValueError for an id not in the pool and
    CheckpointError for a file that is missing, damaged or not a shooter."""
    pool = Path(pool)
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or index < 0:
        raise ValueError(f"shooter id must be an int >= 0, got {index!r}")
    path = shooter_path(pool, index)
    if not path.is_file():
        have = sorted(int(p.stem.split("_")[1]) for p in pool.glob("shooter_*.safetensors")
                      if p.stem.split("_")[1].isdigit())
        raise ValueError(f"shooter id {index} is not in the pool {pool} (it holds "
                         f"{', '.join(map(str, have)) or 'no shooters'}; make one with: python -m "
                         f"mpr_ros.football_pool train --out {pool})")
    tensors, meta = load_checkpoint(path)
    if meta.get("kind") != SHOOTER_KIND:
        raise CheckpointError(f"{path} is not a football shooter (kind {meta.get('kind')!r}, expected "
                              f"{SHOOTER_KIND!r})")
    net = ShooterNet(meta["rnn_hidden"], meta["fc_hidden"])
    try:
        net.load_state_dict(tensors)
    except RuntimeError as e:
        raise CheckpointError(f"{path}: weights do not fit the shooter network: {e}") from None
    return Shooter(net, f"pi_{index}", seed)


def parse_shooter_ids(text: str, name: str = "shooters") -> tuple[int, ...]:
    """'0,0,1,2' -> (0, 0, 1, 2); a clear error for anything else."""
    try:
        ids = tuple(int(x) for x in str(text).split(",") if x.strip())
    except ValueError:
        raise ValueError(f"{name} must be a comma list of shooter ids such as '0,0,1,2', "
                         f"got {text!r}") from None
    if not ids or any(i < 0 or i >= POOL_SIZE for i in ids):
        raise ValueError(f"{name} must be shooter ids in 0..{POOL_SIZE - 1}, got {text!r}")
    return ids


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
    manifest.update(command="python -m mpr_ros.football_pool " + " ".join(argv), config=cfg.to_dict(),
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


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    p = argparse.ArgumentParser(prog="python -m mpr_ros.football_pool", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="pre-train shooter/goalkeeper pairs (resumes)")
    t.add_argument("--out", type=Path, default=SHIPPED_POOL)
    t.add_argument("--pairs", default=",".join(map(str, range(POOL_SIZE))), help="pair ids (default 0..9)")
    t.add_argument("--iterations", type=int, default=PoolConfig.iterations)
    t.add_argument("--workers", type=int, default=2)
    t.add_argument("--learning-rate", type=float, default=PoolConfig.learning_rate,
                   help="shooter's Adam step")
    t.add_argument("--entropy-coef", type=float, default=PoolConfig.entropy_coef,
                   help="shooter's entropy bonus")
    t.add_argument("--epochs", type=int, default=PoolConfig.epochs, help="shooter's passes per collection")
    r = sub.add_parser("report", help="diversity table and joint-action heatmaps of a pool")
    r.add_argument("--pool", type=Path, default=SHIPPED_POOL)
    r.add_argument("--out", type=Path, required=True)
    r.add_argument("--episodes", type=int, default=10, help="episodes per shooter and goalkeeper")
    r.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if args.command == "train":
        football._require_gfootball()
        if args.iterations < 1 or args.epochs < 1 or args.learning_rate <= 0 or args.entropy_coef < 0:
            p.error("--iterations >= 1, --epochs >= 1, --learning-rate > 0 and --entropy-coef >= 0 are "
                    "required")
        cfg = PoolConfig(iterations=args.iterations, learning_rate=args.learning_rate,
                         entropy_coef=args.entropy_coef, epochs=args.epochs)
        train_pool(args.out, cfg, parse_shooter_ids(args.pairs, "--pairs"), args.workers, argv)
        return 0
    from mpr_ros import football_report
    football_report.report(args.pool, args.out, args.episodes, args.seed)
    return 0


if __name__ == "__main__":
    try:
        raise SystemExit(main())
    except football.FootballNotInstalledError as e:
        raise SystemExit(str(e)) from None
