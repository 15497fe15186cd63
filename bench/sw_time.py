"""Time of the sliced Wasserstein d2 matrix: ours (mpr_ros.distance.sw_d2_matrix) against POT's
ot.sliced_wasserstein_distance called per pair, at equal sample counts and on the same projections.

Both compute the same numbers (test/test_distance.py); the bench checks that again and times the study's
use: the (K, K) matrix of K = 4 training opponents, n (a, a_o) samples each, P projections of 4-d samples.

Usage: python bench/sw_time.py [--samples 2500,10000,40000] [--projections 100] [--repeats 5]
       [--out results/bench_sw_time.csv]
"""
import argparse
import csv
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from mpr_ros.distance import random_projections, sw_d2_matrix  # noqa: E402


def pot_d2_matrix(sets, projections: np.ndarray) -> np.ndarray:
    import ot
    k = len(sets)
    d2 = np.zeros((k, k))
    for i in range(k):
        for j in range(i + 1, k):
            d2[i, j] = d2[j, i] = ot.sliced_wasserstein_distance(sets[i], sets[j], projections=projections.T,
                                                                 p=1)
    return d2


def best_time(fn, repeats: int) -> tuple[float, np.ndarray]:
    times, out = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return min(times), out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", default="2500,10000,40000", help="comma-separated samples per opponent")
    parser.add_argument("--projections", type=int, default=100)
    parser.add_argument("--opponents", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", help="optional CSV file for the figures")
    args = parser.parse_args()
    sizes = [int(s) for s in args.samples.split(",")]
    rng = np.random.default_rng(args.seed)
    proj = random_projections(4, args.projections, rng)
    rows = []
    for n in sizes:
        sets = [rng.uniform(-1, 1, (n, 4)) + [0, 0, 0.1 * k, -0.1 * k] for k in range(args.opponents)]
        ours_s, ours = best_time(lambda: sw_d2_matrix(sets, proj), args.repeats)
        pot_s, pot = best_time(lambda: pot_d2_matrix(sets, proj), args.repeats)
        assert np.allclose(ours, pot, rtol=1e-9, atol=1e-12), (ours, pot)
        print(f"n={n:>6} P={args.projections}: ours {ours_s * 1e3:8.2f} ms, POT {pot_s * 1e3:8.2f} ms, "
              f"POT/ours {pot_s / ours_s:.2f}x (same d2 to 1e-9)")
        rows.append([n, args.projections, args.opponents, f"{ours_s * 1e3:.3f}", f"{pot_s * 1e3:.3f}",
                     f"{pot_s / ours_s:.2f}", platform.node()])
    if args.out:
        with open(args.out, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(["samples_per_opponent", "projections", "opponents", "ours_ms", "pot_ms",
                             "pot_over_ours", "machine"])
            writer.writerows(rows)


if __name__ == "__main__":
    main()
