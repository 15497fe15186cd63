"""Reference attackers on Push, the scale of its returns: a uniformly random attacker and one that heads
straight for the target (the action along the larger axis of the target's offset), against every defender
of the study, with the defender started on the target (the env's default) and uniformly (MPE's spawn).

Heading for the target is the best memoryless plan when the defender does not guard the target; a guarding
defender (started on it) makes it collide, which is where knowing the defender's d pays.

Usage: python bench/push_baselines.py [--episodes 1000] [--out results/push_baselines.csv]
"""
import argparse
import sys
from pathlib import Path

import numpy as np

from results_csv import append_rows  # bench/, this script's folder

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
            for name, attacker in (("random", uniformly_random), ("head_for_target", head_for_target)):
                row[name] = round(mean_return(cfg, attacker, d, args.episodes, args.seed), 3)
            rows.append(row)
            print(f"defender start {start:7s} d={d:<4g}: random {row['random']:7.2f}, head for target "
                  f"{row['head_for_target']:7.2f}")
    if args.out:
        append_rows(args.out, rows)


if __name__ == "__main__":
    main()
