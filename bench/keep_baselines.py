"""Reference keepers on Keep, the scale of its returns: doing nothing, the best memoryless feedback law
(force = -k x - c v, clipped; k and c from a grid), and an oracle that knows the pull and cancels it.

Against random test opponents (the paper's ranges), for the env's ball mass and, for comparison, MPE's
mass 1. The gap between the feedback law and the oracle is what modelling the opponent can win.

Usage: python bench/keep_baselines.py [--episodes 1000] [--out results/keep_baselines.csv]
"""
import argparse
import csv
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from mpr_ros.envs.keep import KeepBatch, KeepConfig, puller_force, sample_test_opponents  # noqa: E402

GAINS = [1, 2, 5, 10, 20, 40, 80, 160, 320]
DAMPINGS = [0, 0.5, 1, 2, 4, 8, 16]


def mean_return(cfg: KeepConfig, keeper, episodes: int, seed: int) -> float:
    env = KeepBatch(episodes, cfg, seed=seed)
    opponents = sample_test_opponents(episodes, np.random.default_rng(seed))
    obs, total = env.reset(), np.zeros(episodes)
    for _ in range(cfg.episode_length):
        pull = puller_force(obs, opponents)
        force = np.clip(keeper(obs[:, :2].astype(float), obs[:, 2:].astype(float), pull),
                        -cfg.max_force, cfg.max_force)
        obs, r, _ = env.step(force, pull)
        total += r
    return float(total.mean())


def best_over_grid(cfg, make, episodes, seed):
    return max((mean_return(cfg, make(k, c), episodes, seed), k, c) for k in GAINS for c in DAMPINGS)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", help="optional CSV file for the figures")
    args = parser.parse_args()
    rows = []
    for mass in sorted({KeepConfig().mass, 1.0}):
        cfg = KeepConfig(mass=mass)
        zero = mean_return(cfg, lambda x, v, f: 0 * x, args.episodes, args.seed)
        pd = best_over_grid(cfg, lambda k, c: (lambda x, v, f: -k * x - c * v), args.episodes, args.seed)
        oracle = best_over_grid(cfg, lambda k, c: (lambda x, v, f: -f - k * x - c * v), args.episodes,
                                args.seed)
        print(f"mass {mass:g}: nothing {zero:.2f}, best feedback law {pd[0]:.2f} (k={pd[1]}, c={pd[2]}), "
              f"cancelling the pull {oracle[0]:.2f} (k={oracle[1]}, c={oracle[2]})")
        rows.append([mass, f"{zero:.3f}", f"{pd[0]:.3f}", pd[1], pd[2], f"{oracle[0]:.3f}", oracle[1],
                     oracle[2]])
    if args.out:
        with open(args.out, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["mass", "nothing", "feedback", "feedback_k", "feedback_c", "oracle", "oracle_k",
                        "oracle_c"])
            w.writerows(rows)


if __name__ == "__main__":
    main()
