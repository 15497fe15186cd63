"""Reference attackers on Push, the scale of its returns: a uniformly random attacker, the best of the five
constant actions (one action every step; idle is action 0), and a scripted attacker that heads for the
target and brakes (`head_for_target`), against every defender of the study, with the defender started on
the target (the env's default) and uniformly (MPE's spawn).

Heading for the target is the best memoryless plan when the defender does not guard the target; a guarding
defender (started on it) makes it collide, which is where knowing the defender's d pays.

Usage: python bench/push_baselines.py [--episodes 1000] [--out results/push_baselines.csv]
(--out writes the CSV afresh: one row per defender start and d, the figures the README cites.)
"""
import argparse
import csv
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from mpr_ros.envs.push import (DEFENDER_STARTS, NUM_ACTIONS, TEST_THRESHOLD, TRAIN_THRESHOLDS,  # noqa: E402
                               PushBatch, PushConfig, ACTION_DIRECTIONS, defender_action)


def head_for_target(obs: np.ndarray, rng, cfg: PushConfig = PushConfig()) -> np.ndarray:
    """The action whose two-step prediction (this force, then coasting) ends nearest the target: it brakes
    instead of overshooting at full speed."""
    offset, vel = obs[:, None, :2].astype(float), obs[:, None, 4:].astype(float)  # target - attacker
    accel = ACTION_DIRECTIONS[None] * cfg.attacker_accel / cfg.attacker_mass
    new_vel = vel * (1 - cfg.damping) + accel * cfg.dt
    ahead = offset - vel * cfg.dt - new_vel * cfg.dt
    return np.linalg.norm(ahead, axis=2).argmin(axis=1)


def uniformly_random(obs: np.ndarray, rng) -> np.ndarray:
    return rng.integers(0, NUM_ACTIONS, len(obs))


ACTION_NAMES = ("idle", "-x", "+x", "-y", "+y")  # mpr_ros/envs/push.py: 0 no force, 1 -x, 2 +x, 3 -y, 4 +y
assert len(ACTION_NAMES) == NUM_ACTIONS


def constant(action: int):
    """An attacker that plays one action every step."""
    return lambda obs, rng: np.full(len(obs), action)


def mean_return(cfg: PushConfig, attacker, d: float, episodes: int, seed: int) -> float:
    env = PushBatch(episodes, cfg, seed=seed)
    rng = np.random.default_rng(seed)
    obs, opp = env.reset()
    total = np.zeros(episodes)
    for _ in range(cfg.episode_length):
        obs, opp, r, _ = env.step(attacker(obs, rng), defender_action(opp, d))
        total += r
    return float(total.mean())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, help="append the figures to this CSV")
    args = parser.parse_args()
    rows = []
    for start in DEFENDER_STARTS:
        cfg = PushConfig(defender_start=start)
        for d in sorted((*TRAIN_THRESHOLDS, TEST_THRESHOLD)):
            row = {"defender_start": start, "d": d, "episodes": args.episodes, "seed": args.seed}
            row["random"] = round(mean_return(cfg, uniformly_random, d, args.episodes, args.seed), 3)
            constants = [mean_return(cfg, constant(a), d, args.episodes, args.seed)
                         for a in range(NUM_ACTIONS)]
            best = int(np.argmax(constants))
            row["best_constant"] = round(constants[best], 3)
            row["best_constant_action"] = ACTION_NAMES[best]
            row["head_for_target"] = round(mean_return(cfg, head_for_target, d, args.episodes, args.seed), 3)
            rows.append(row)
            print(f"defender start {start:7s} d={d:<4g}: random {row['random']:7.2f}, best constant action "
                  f"({row['best_constant_action']}) {row['best_constant']:7.2f}, head for target "
                  f"{row['head_for_target']:7.2f}")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        with open(args.out, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)


if __name__ == "__main__":
    main()
