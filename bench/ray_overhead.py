"""What running a study on Ray costs: Ray's overhead per run, and a Push study's runs per hour on a 2-CPU
local Ray cluster against the local pool's with 2 workers.

1. One DQN Push run (default 50,000 steps, seed 0), in this process (train_run called here) and as a Ray task
   on a 1-CPU cluster started here (the path `study --ray` takes: RayPool, the run's claim, its
   progress reports), in pairs ordered A B, B A, A B; each side warmed up first by a short run (the imports,
   the Ray worker). Figure: overhead = ray_s / local_s - 1 per pair, and its median (goal <= 0.05).
2. The study `python -m mpr_ros.study --methods dqn --seeds 0,1,2,3 --total-steps N`, whole processes, with
   the local pool (--workers 2) and with --ray local:2 (which starts its cluster and stops it: counted), in
   pairs ordered A B, B A. Figure: runs per hour on Ray / the local pool's = local_s / ray_s per pair, and
   its median (goal >= 0.95).

The machine's other load moves every time; the pairs' ratios are the figures, not their seconds. Run it
niced beside other work (``nice -n 15``): the rows record the niceness and the load average at the start.

Usage: python bench/ray_overhead.py [--run-steps 50000] [--pairs 3] [--study-steps 20000] [--study-pairs 2]
           [--out results/bench_ray_overhead.csv]
"""
import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from results_csv import append_rows  # bench/, this script's folder

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
from mpr_ros.studies.config import StudyConfig  # noqa: E402
from mpr_ros.studies.run import RayPool  # noqa: E402
from mpr_ros.studies.push import train_run  # noqa: E402


def per_run_overhead(steps: int, pairs: int, tmp: Path) -> list[tuple[float, float]]:
    """[(in-process s, Ray task s)] of one DQN run of ``steps`` env steps, pair by pair."""
    cfg = StudyConfig(methods=("dqn",), seeds=(0,), total_steps=steps)
    warm = StudyConfig(methods=("dqn",), seeds=(0,), total_steps=2000)
    pool = RayPool("local:1")
    try:
        def local(out):
            t0 = time.perf_counter()
            train_run(cfg, "dqn", 0, out)
            return time.perf_counter() - t0

        def ray(out):
            t0 = time.perf_counter()
            pool.submit(train_run, cfg, "dqn", 0, out).result()
            pool.steps()
            return time.perf_counter() - t0

        train_run(warm, "dqn", 0, tmp / "warm_local")
        pool.submit(train_run, warm, "dqn", 0, tmp / "warm_ray").result()
        out = []
        for i in range(pairs):
            sides = {}
            for name in ("ray", "local") if i % 2 else ("local", "ray"):
                sides[name] = (local if name == "local" else ray)(tmp / f"run_{name}_{i}")
            out.append((sides["local"], sides["ray"]))
            print(f"  run pair {i + 1}: in-process {sides['local']:.2f} s, Ray task {sides['ray']:.2f} s, "
                  f"overhead {sides['ray'] / sides['local'] - 1:+.3f}", flush=True)
        return out
    finally:
        pool.close()


def study_wall(steps: int, ray: bool, out: Path) -> float:
    cmd = [sys.executable, "-m", "mpr_ros.study", "--methods", "dqn", "--seeds", "0,1,2,3", "--total-steps",
           str(steps), "--quiet", "--out", str(out), *(["--ray", "local:2"] if ray else ["--workers", "2"])]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{done.stderr[-2000:]}")
    return wall


def study_throughput(steps: int, pairs: int, tmp: Path) -> list[tuple[float, float]]:
    """[(local pool s, Ray s)] of the 4-run study, pair by pair."""
    out = []
    for i in range(pairs):
        sides = {}
        for ray in (True, False) if i % 2 else (False, True):
            sides[ray] = study_wall(steps, ray, tmp / f"study_{'ray' if ray else 'local'}_{i}")
        out.append((sides[False], sides[True]))
        print(f"  study pair {i + 1}: local pool {sides[False]:.1f} s, Ray {sides[True]:.1f} s, runs per "
              f"hour Ray / local {sides[False] / sides[True]:.3f}", flush=True)
    return out


def rows(part: str, steps: int, pairs: list, figures: list, context: dict, command: str) -> list[dict]:
    return [{"part": part, "steps": steps, "pair": i + 1, "local_s": round(a, 2), "ray_s": round(r, 2),
             "figure": round(f, 4), **context, "command": command}
            for i, ((a, r), f) in enumerate(zip(pairs, figures))]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run-steps", type=int, default=50_000, help="env steps of the one run (part 1)")
    p.add_argument("--pairs", type=int, default=3, help="pairs of part 1 (0: leave it out)")
    p.add_argument("--study-steps", type=int, default=20_000, help="env steps per run of the study (part 2)")
    p.add_argument("--study-pairs", type=int, default=2, help="pairs of part 2 (0: leave it out)")
    p.add_argument("--out", type=Path, help="append the figures to this CSV")
    args = p.parse_args(argv)
    context = {"nice": os.nice(0), "cpus": os.cpu_count(), "load1_at_start": round(os.getloadavg()[0], 2)}
    command = (f"python bench/ray_overhead.py --run-steps {args.run_steps} --pairs {args.pairs} "
               f"--study-steps {args.study_steps} --study-pairs {args.study_pairs}")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        if args.pairs:  # 0 leaves part 1 out
            print(f"1. one DQN Push run of {args.run_steps} steps, in this process and as a Ray task",
                  flush=True)
            runs = per_run_overhead(args.run_steps, args.pairs, tmp)
            overhead = [r / a - 1 for a, r in runs]
            print(f"Ray's overhead per run (median of {len(runs)} pairs): {np.median(overhead):+.3f} "
                  f"(goal <= 0.05)")
            if args.out:  # each part's rows as soon as it is done: a bench stopped early keeps the first
                append_rows(args.out, rows("run_overhead", args.run_steps, runs, overhead, context, command))
        if not args.study_pairs:
            return 0
        print(f"2. the study --methods dqn --seeds 0,1,2,3 --total-steps {args.study_steps}: local pool "
              f"(2 workers) and Ray (local:2)", flush=True)
        studies = study_throughput(args.study_steps, args.study_pairs, tmp)
    throughput = [a / r for a, r in studies]
    print(f"runs per hour on Ray / the local pool (median of {len(studies)} pairs): "
          f"{np.median(throughput):.3f} (goal >= 0.95)")
    if args.out:
        append_rows(args.out, rows("study_runs_per_hour_ratio", args.study_steps, studies, throughput,
                                   context, command))
    return 0


if __name__ == "__main__":
    sys.exit(main())
