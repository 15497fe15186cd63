"""Env-steps per second: batched KeepBatch (random keeper, scripted pullers) against its own PettingZoo face,
KeepParallelEnv, stepping one episode at a time (the peer: what a per-env loop would pay).

Usage: python bench/keep_steps.py [--seconds 3] [--num-envs 1024] [--out results/bench_keep_steps.csv]
"""
import argparse
import csv
import platform
import sys
import time
from pathlib import Path

import numpy as np

# Run as a plain script from a source checkout, where mpr_ros need not be installed.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from mpr_ros.envs.keep import (TRAIN_OPPONENTS, KeepBatch, KeepParallelEnv, Puller,  # noqa: E402
                               puller_force)


def bench_keep_batch(num_envs: int, seconds: float, seed: int) -> float:
    batch = KeepBatch(num_envs, seed=seed)
    rng = np.random.default_rng(seed)
    # Mixed opponents, one per env, as training draws them.
    opponents = np.resize(np.array(TRAIN_OPPONENTS), (num_envs, 3))
    bound = batch.config.max_force
    obs = batch.reset()
    steps = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        keeper = rng.uniform(-bound, bound, (num_envs, 2))
        obs, _, truncated = batch.step(keeper, puller_force(obs, opponents))
        steps += 1
        if truncated:
            obs = batch.reset()
    return num_envs * steps / (time.perf_counter() - start)


def bench_parallel_env(seconds: float, seed: int) -> float:
    env = KeepParallelEnv()
    obs, _ = env.reset(seed=seed)
    env.action_space("keeper").seed(seed)
    puller = Puller(*TRAIN_OPPONENTS[0])
    steps = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        actions = {"keeper": env.action_space("keeper").sample(),
                   "puller": puller.act(obs["puller"][None])[0]}
        obs, _, _, trunc, _ = env.step(actions)
        steps += 1
        if any(trunc.values()):
            obs, _ = env.reset()
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="time per measurement")
    parser.add_argument("--num-envs", type=int, default=1024, help="envs in the KeepBatch")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", help="optional CSV file for the figures")
    args = parser.parse_args()
    if args.seconds <= 0 or args.num_envs < 1:
        parser.error("--seconds must be > 0 and --num-envs >= 1")

    batched = bench_keep_batch(args.num_envs, args.seconds, args.seed)
    single = bench_parallel_env(args.seconds, args.seed)
    print(f"KeepBatch(num_envs={args.num_envs}): {batched:,.0f} env-steps/s")
    print(f"KeepParallelEnv, one episode at a time: {single:,.0f} env-steps/s")
    print(f"ratio: {batched / single:.1f}x")
    if args.out:
        with open(args.out, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["impl", "num_envs", "seconds", "env_steps_per_s", "machine"])
            writer.writerow(["keep_batch", args.num_envs, args.seconds, f"{batched:.0f}", platform.node()])
            writer.writerow(["keep_parallel_env", 1, args.seconds, f"{single:.0f}", platform.node()])


if __name__ == "__main__":
    main()
