"""Env-steps per second: batched PushBatch (random attacker, rule defender) against mpe2 simple_push_v3.

Usage: python bench/push_steps.py [--seconds 3] [--num-envs 1024] [--out push_steps.csv]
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
from mpr_ros.envs.push import NUM_ACTIONS, TRAIN_THRESHOLDS, PushBatch, defender_action  # noqa: E402


def bench_push_batch(num_envs: int, seconds: float, seed: int) -> float:
    batch = PushBatch(num_envs, seed=seed)
    rng = np.random.default_rng(seed)
    # Mixed thresholds, one per env, as training draws opponents.
    d = np.resize(np.array(TRAIN_THRESHOLDS), num_envs)
    _, opp = batch.reset()
    steps = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        ego_a = rng.integers(0, NUM_ACTIONS, size=num_envs)
        _, opp, _, truncated = batch.step(ego_a, defender_action(opp, d))
        steps += 1
        if truncated:
            _, opp = batch.reset()
    return num_envs * steps / (time.perf_counter() - start)


def bench_mpe2(seconds: float, seed: int) -> float:
    from mpe2 import simple_push_v3
    env = simple_push_v3.parallel_env(max_cycles=25, continuous_actions=False)
    env.reset(seed=seed)
    for i, agent in enumerate(env.possible_agents):
        env.action_space(agent).seed(seed + i)
    steps = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        _, _, _, trunc, _ = env.step({a: env.action_space(a).sample() for a in env.agents})
        steps += 1
        if any(trunc.values()):
            env.reset()
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="time per measurement")
    parser.add_argument("--num-envs", type=int, default=1024, help="envs in the PushBatch")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", help="optional CSV file for the figures")
    args = parser.parse_args()
    if args.seconds <= 0 or args.num_envs < 1:
        parser.error("--seconds must be > 0 and --num-envs >= 1")

    batched = bench_push_batch(args.num_envs, args.seconds, args.seed)
    mpe = bench_mpe2(args.seconds, args.seed)
    ratio = batched / mpe
    print(f"PushBatch(num_envs={args.num_envs}): {batched:,.0f} env-steps/s")
    print(f"mpe2 simple_push_v3 parallel_env: {mpe:,.0f} env-steps/s")
    print(f"ratio: {ratio:.1f}x (goal >= 50x)")
    if args.out:
        with open(args.out, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["impl", "num_envs", "seconds", "env_steps_per_s", "machine"])
            writer.writerow(["push_batch", args.num_envs, args.seconds, f"{batched:.0f}", platform.node()])
            writer.writerow(["mpe2_simple_push_v3", 1, args.seconds, f"{mpe:.0f}", platform.node()])


if __name__ == "__main__":
    main()
