"""What one lockstep turn's work costs when its process slept before it: the Push env's step and phi's step,
called back to back (warm) and with a sleep between calls (as each process of the lockstep idles between
its turns), and the same sleeping loop with the host's idle CPUs held in the kernel's polling idle state
(``/dev/cpu_dma_latency`` at 0 us, the PM QoS request that tuned's latency-performance profile makes; root
only).

Per workload and round: the p50 and p99 of one call in us, in the three conditions; the rounds alternate
the conditions' order. Figures: sleeping / warm (what a sleep costs the next call) and sleeping with
polling idle / warm (how much of that the idle state is).

Usage: python bench/cold_work.py [--rounds 3] [--calls 3000] [--sleep-us 600]
       [--out results/bench_cold_work.csv]
"""
import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from results_csv import append_rows, cpu_times, polling_idle, steal_percent  # bench/, this script's folder

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from mpr_ros.policy import load_encoder  # noqa: E402
from mpr_ros.simulation import Simulation  # noqa: E402

CHECKPOINT = REPO / "mpr_ros" / "data" / "push_mpr_nors.safetensors"
CONDITIONS = ("warm", "sleeping", "sleeping_poll_idle")


def workloads():
    """name -> one call of the work a lockstep turn does."""
    sim = Simulation("push", "test", seed=0)
    sim.start_episode()
    encoder, _ = load_encoder(CHECKPOINT, "push")
    rng = np.random.default_rng(0)
    obs = np.zeros(len(sim.obs_labels))

    def env_step():
        nonlocal obs
        obs, _, _, done = sim.step(int(rng.integers(sim.spec.num_actions)))
        if done:
            obs = sim.start_episode()[2]

    def phi_step():
        encoder.step(obs)
        if encoder.state is not None and rng.random() < 1 / sim.episode_length:  # a new episode now and then
            encoder.reset()

    return {"push_env_step": env_step, "phi_step": phi_step}


def timed_calls(call, calls: int, sleep_s: float) -> np.ndarray:
    out = np.empty(calls)
    for i in range(calls):
        if sleep_s:
            time.sleep(sleep_s)
        t0 = time.perf_counter_ns()
        call()
        out[i] = time.perf_counter_ns() - t0
    return out / 1e3


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--calls", type=int, default=3000, help="timed calls per workload and condition")
    p.add_argument("--sleep-us", type=int, default=600, help="the sleep before each call when sleeping")
    p.add_argument("--out", type=Path, help="append one row per round and workload to this CSV")
    args = p.parse_args(argv)
    work = workloads()
    for call in work.values():  # the first calls pay for imports and allocations
        timed_calls(call, 500, 0)
    rows = []
    for r in range(args.rounds):
        order = CONDITIONS if r % 2 == 0 else CONDITIONS[::-1]
        before = cpu_times()
        times = {}
        for condition in order:
            with polling_idle(condition == "sleeping_poll_idle"):
                sleep_s = 0 if condition == "warm" else args.sleep_us / 1e6
                for name, call in work.items():
                    times[name, condition] = timed_calls(call, args.calls, sleep_s)
        steal = steal_percent(before, cpu_times())
        for name in work:
            row = {"round": r, "workload": name, "calls": args.calls, "sleep_us": args.sleep_us}
            for c in CONDITIONS:
                row[f"{c}_p50_us"] = round(float(np.percentile(times[name, c], 50)), 1)
                row[f"{c}_p99_us"] = round(float(np.percentile(times[name, c], 99)), 1)
            row["sleeping_vs_warm"] = round(row["sleeping_p50_us"] / row["warm_p50_us"], 3)
            row["poll_idle_vs_warm"] = round(row["sleeping_poll_idle_p50_us"] / row["warm_p50_us"], 3)
            row["steal_pct"] = steal
            rows.append(row)
            print(", ".join(f"{k} {v}" for k, v in row.items()), flush=True)
    for name in work:
        mine = [row for row in rows if row["workload"] == name]
        print(f"{name}: p50 warm {statistics.median(x['warm_p50_us'] for x in mine):.1f} us; after a "
              f"{args.sleep_us} us sleep {statistics.median(x['sleeping_vs_warm'] for x in mine):.2f}x that, "
              f"{statistics.median(x['poll_idle_vs_warm'] for x in mine):.2f}x with polling idle")
    if args.out:
        append_rows(args.out, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
