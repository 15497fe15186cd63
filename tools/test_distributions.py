"""The distributions behind the suite's learning and readout thresholds.

A learning run's trajectory depends on the CPU's floating-point path, so a threshold read off one run passes
on one machine and fails on another. This command measures each statistic a test asserts over many seeds (a
new seed is a new trajectory, as a new CPU is), for the method as the test runs it ("correct") and for a
broken one, and sets each threshold from the measured spread:

    threshold = mean - 4 std (sample std over the seeds), for a statistic that must be large,
                but no higher than midway between the lowest correct run and the highest broken one

so that, under a normal model of the spread, a correct implementation passes with probability 0.99997 on any
machine. Counts of episodes are rounded down to an integer. Every broken variant falls below the threshold
of at least one metric its test asserts (test/test_thresholds.py holds that), so a broken method fails it.

    python tools/test_distributions.py --stat all                 # every statistic, default seeds
    python tools/test_distributions.py --stat push_learning --seeds 0-11 --workers 2
    python tools/test_distributions.py --summary                  # only recompute summary.csv / .md

Writes results/test_distributions/<stat>.csv (one row per seed and variant, appended as each finishes, so a
stopped run resumes where it stopped), config.json (the command's settings), summary.csv (per statistic:
n, mean, std, min, max, threshold, broken max) and summary.md. The tests read their thresholds from
summary.csv (test/thresholds.py); test/test_thresholds.py recomputes summary.csv from the per-seed files.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "test")]  # the statistics are the tests' own functions

OUT = REPO / "results" / "test_distributions"
SIGMAS = 4.0


# --- the statistics, each exactly as its test computes it ---------------------------------------

def _break_phi(learner, variant: str, seed: int):
    """zeroed: every phi weight 0, so z is constant; init: phi re-initialised (an untrained MPR)."""
    import torch

    if variant == "zeroed":
        with torch.no_grad():
            for p in learner.phi.parameters():
                p.zero_()
    elif variant == "init":
        torch.manual_seed(10_000 + seed)
        for module in learner.phi.modules():
            if module is not learner.phi and hasattr(module, "reset_parameters"):
                module.reset_parameters()
    return learner


def _push_references(learner, seed: int, episodes: int = 200) -> dict:
    """Reference representations of phi as the study makes them: the final-step representations of each
    training defender's episodes, to be averaged (a re-initialised phi needs its own)."""
    from mpr_ros.simulation import Simulation, evaluate_in_process

    sim, finals = Simulation("push", "train", 50_000 + seed), {}

    def observe(episode, opponent, step, z):
        if step == sim.episode_length:
            finals.setdefault(opponent, []).append(z)

    evaluate_in_process(learner, sim, episodes, observe=observe)
    return finals


def _scalars(stats: dict) -> dict:
    return {k: v for k, v in stats.items() if not isinstance(v, dict)}


def graph_readout(seed: int, variant: str) -> dict:
    """test_graph: the shipped checkpoint's readouts, 200 episodes against d = 0.5 and 400 against the
    training defenders, the episodes drawn from ``seed``."""
    import torch

    from mpr_ros.policy import SHIPPED_CHECKPOINT, load_learner
    from readouts import push_readout_stats

    torch.set_num_threads(1)
    learner, meta = load_learner(SHIPPED_CHECKPOINT)
    if variant != "correct":
        learner = _break_phi(learner, variant, seed)
        if variant == "init":
            finals = _push_references(learner, seed)
            meta = {**meta, "reference_representations":
                    [np.mean(finals[lab], axis=0).tolist() for lab in meta["opponents"]]}
    return _scalars(push_readout_stats(learner, meta, seed))


def offline_fit(seed: int, variant: str) -> dict:
    """test_recorder: phi fitted from the sample bags (40 epochs from the shipped checkpoint, the fit's
    seed ``seed``), its rank correlation with the bags' d2 and its readouts (episodes of seed 0, as the
    test plays them)."""
    import torch

    from mpr_ros.fit import FitConfig
    from mpr_ros.nodes.bag_training import fit_from_bags
    from mpr_ros.representation import PhiConfig
    from mpr_ros.policy import SHIPPED_CHECKPOINT, load_learner
    from readouts import push_readout_stats

    torch.set_num_threads(1)
    lr = 1e-12 if variant == "frozen" else FitConfig().phi.learning_rate
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "phi.safetensors"
        report = fit_from_bags([REPO / "bags"], out,
                               FitConfig(epochs=40, seed=seed, phi=PhiConfig(learning_rate=lr)),
                               start=SHIPPED_CHECKPOINT, log=lambda line: None)
        learner, meta = load_learner(out)
    if variant == "zeroed":
        learner = _break_phi(learner, "zeroed", seed)
    return {"final_correlation": report["correlations"][-1], **_scalars(push_readout_stats(learner, meta, 0))}


def fit_push(seed: int, variant: str) -> dict:
    """test_fit: the fitting routine on 200 random-ego Push episodes (episodes and fit seeded by seed)."""
    import torch

    from mpr_ros.fit import fit
    from test_fit import FIT_CONFIG, push_episodes

    torch.set_num_threads(1)
    cfg = dataclasses.replace(FIT_CONFIG, seed=seed)
    if variant == "frozen":
        cfg = dataclasses.replace(cfg, learning_rate=1e-12)
    result = fit(push_episodes(50, seed=seed + 2), cfg)
    c = result.correlations
    return {"initial_correlation": c[0], "final_correlation": c[-1],
            "correlation_gain": float(np.mean(c[-10:]) - c[0]),
            "eval_loss_reduction": 1.0 - result.eval_losses[-1] / result.eval_losses[0]}


def push_learning(seed: int, variant: str) -> dict:
    """test_study: DQN+MPR-NoRS after 20,000 steps against d = 0.5, minus a uniformly random attacker."""
    from test_study import learned_minus_random

    return {"learned_minus_random": learned_minus_random(seed, broken=variant == "frozen")}


def push_learning_12k(seed: int, variant: str) -> dict:
    """The same at 12,000 steps, the budget the test had first (reported: why it is 20,000 now)."""
    from test_study import learned_minus_random

    gain = learned_minus_random(seed, broken=variant == "frozen", total_steps=12_000)
    return {"learned_minus_random": gain}


def keep_learning(seed: int, variant: str) -> dict:
    """test_keep_study: PPO+MPR-NoRS after 96,000 steps against random test opponents, minus doing nothing."""
    from test_keep_study import learned_minus_zero

    return {"learned_minus_zero": learned_minus_zero(seed, broken=variant == "frozen")}


def ppo_categorical(seed: int, variant: str) -> dict:
    """test_football_pool: the categorical PPO picks the action its one-hot observation names."""
    from test_football_pool import categorical_accuracy

    return {"greedy_accuracy": categorical_accuracy(seed, broken=variant == "frozen")}


# name: (function, default seeds, variants (the first is the correct one), metrics the test asserts,
# metrics only reported: their spread is too wide for a threshold that means anything)
STATS = {
    "graph_readout": (graph_readout, range(20), ("correct", "zeroed", "init"),
                      ("neighbour_readouts", "balanced_accuracy"), ()),
    "offline_fit": (offline_fit, range(12), ("correct", "frozen", "zeroed"),
                    ("final_correlation", "balanced_accuracy"), ("neighbour_readouts",)),
    "fit_push": (fit_push, range(12), ("correct", "frozen"),
                 ("eval_loss_reduction",), ("final_correlation", "correlation_gain")),
    "push_learning": (push_learning, range(12), ("correct", "frozen"), ("learned_minus_random",), ()),
    "push_learning_12k": (push_learning_12k, range(12), ("correct", "frozen"), (), ("learned_minus_random",)),
    "keep_learning": (keep_learning, range(12), ("correct", "frozen"), ("learned_minus_zero",), ()),
    "ppo_categorical": (ppo_categorical, range(20), ("correct", "frozen"), ("greedy_accuracy",), ()),
}
BROKEN_SEEDS = 3  # broken variants need only show they fall below the threshold
COUNTS = {"neighbour_readouts"}


def _run(stat: str, seed: int, variant: str) -> dict:
    t0 = time.perf_counter()
    row = STATS[stat][0](seed, variant)
    return {"seed": seed, "variant": variant, **row, "wall_s": round(time.perf_counter() - t0, 2)}


def _done(path: Path) -> set:
    if not path.is_file():
        return set()
    with open(path, newline="") as f:
        return {(int(r["seed"]), r["variant"]) for r in csv.DictReader(f)}


def _append(path: Path, row: dict) -> None:
    """One row, in the columns of the file's header (a new file takes the row's)."""
    fields = list(row)
    if path.is_file():
        with open(path, newline="") as f:
            fields = next(csv.reader(f))
        if set(fields) != set(row):
            raise ValueError(f"{path} has the columns {fields}, this row {list(row)}")
    with open(path, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        if f.tell() == 0:
            w.writeheader()
        w.writerow(row)


def measure(stats: list[str], seeds: list[int] | None, workers: int) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    jobs = []
    for stat in stats:
        fn, default_seeds, variants, _, _ = STATS[stat]
        chosen = list(seeds) if seeds is not None else list(default_seeds)
        done = _done(OUT / f"{stat}.csv")
        for variant in variants:
            for seed in (chosen if variant == variants[0] else chosen[:BROKEN_SEEDS]):
                if (seed, variant) not in done:
                    jobs.append((stat, seed, variant))
    print(f"{len(jobs)} runs to do", flush=True)
    with ProcessPoolExecutor(workers) as pool:
        futures = {pool.submit(_run, *job): job for job in jobs}
        for fut in as_completed(futures):
            stat, seed, variant = futures[fut]
            try:
                row = fut.result()
            except Exception as exc:  # one failed run is reported, the others go on
                print(f"{stat} seed {seed} {variant}: FAILED: {exc!r}", flush=True)
                continue
            _append(OUT / f"{stat}.csv", row)
            print(f"{stat} seed {seed} {variant}: "
                  + ", ".join(f"{k} {v:.4g}" for k, v in row.items() if k not in ("seed", "variant")),
                  flush=True)


def summarize(out: Path = OUT) -> list[dict]:
    """summary rows from the per-seed files (test/test_thresholds.py recomputes them the same way)."""
    rows = []
    for stat, (_, _, variants, asserted, reported) in STATS.items():
        path = out / f"{stat}.csv"
        if not path.is_file():
            continue
        with open(path, newline="") as f:
            data = list(csv.DictReader(f))
        for metric in asserted + reported:
            good = np.array([float(r[metric]) for r in data if r["variant"] == variants[0]])
            broken = {v: [float(r[metric]) for r in data if r["variant"] == v] for v in variants[1:]}
            mean, std = float(good.mean()), float(good.std(ddof=1)) if len(good) > 1 else math.nan
            threshold = mean - SIGMAS * std
            below = [max(b) for b in broken.values() if b and max(b) < good.min()]
            if below:
                # no closer to the correct runs than midway to the broken ones below them (a spread of 0
                # over the seeds does not say the next machine cannot differ)
                threshold = min(threshold, (good.min() + max(below)) / 2)
            if metric in COUNTS:
                threshold = math.floor(threshold)
            rows.append({
                "stat": stat, "metric": metric, "asserted": metric in asserted, "n": len(good),
                "mean": round(mean, 6), "std": round(std, 6),
                "min": round(float(good.min()), 6), "max": round(float(good.max()), 6),
                "threshold": round(threshold, 6),
                "broken": ";".join(f"{v}:{max(b):.4g}" for v, b in broken.items() if b),
                # the broken variants every run of which falls below the threshold
                "fails": ";".join(v for v, b in broken.items() if b and max(b) < round(threshold, 6)),
            })
    return rows


def write_summary(rows: list[dict]) -> None:
    with open(OUT / "summary.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    lines = ["# Distributions behind the suite's thresholds", "",
             "Written by `python tools/test_distributions.py --summary` from the per-seed files here. "
             f"threshold = mean - {SIGMAS:g} std (sample std), or midway between the lowest correct and the "
             "highest broken run when that is lower; counts rounded down. A test passes when its statistic "
             "is >= the threshold. broken: the largest value of each broken variant (3 seeds); fails: the "
             "broken variants all of whose runs fall below the threshold. Each broken variant fails at least "
             "one asserted metric of its statistic. Metrics not asserted are reported only: their spread "
             "leaves no threshold that means anything.", "",
             "| statistic | metric | asserted | n | mean | std | min | max | threshold | broken (max) | "
             "fails |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['stat']} | {r['metric']} | {'yes' if r['asserted'] else 'no'} | {r['n']} | "
                     f"{r['mean']:.4g} | {r['std']:.3g} | "
                     f"{r['min']:.4g} | {r['max']:.4g} | {r['threshold']:.4g} | {r['broken']} | "
                     f"{r['fails'] or '-'} |")
    (OUT / "summary.md").write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--stat", default="all", help=f"comma-separated, or all: {', '.join(STATS)}")
    ap.add_argument("--seeds", help="e.g. 0-11 or 0,3,5 (default: each statistic's own)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--summary", action="store_true", help="only recompute summary.csv and summary.md")
    args = ap.parse_args(argv)
    stats = list(STATS) if args.stat == "all" else args.stat.split(",")
    unknown = [s for s in stats if s not in STATS]
    if unknown:
        ap.error(f"unknown statistic {unknown}; expected some of {list(STATS)}")
    seeds = None
    if args.seeds:
        if "-" in args.seeds:
            a, b = args.seeds.split("-")
            seeds = list(range(int(a), int(b) + 1))
        else:
            seeds = [int(s) for s in args.seeds.split(",")]
    if not args.summary:
        OUT.mkdir(parents=True, exist_ok=True)
        (OUT / "config.json").write_text(json.dumps(
            {"sigmas": SIGMAS, "broken_seeds": BROKEN_SEEDS,
             "stats": {k: {"default_seeds": list(v[1]), "variants": list(v[2]), "asserted": list(v[3]),
                           "reported": list(v[4])} for k, v in STATS.items()}}, indent=1) + "\n")
        measure(stats, seeds, args.workers)
    rows = summarize()
    if rows:
        write_summary(rows)
        for r in rows:
            print(f"{r['stat']}.{r['metric']}: n {r['n']}, mean {r['mean']:.4g} +- {r['std']:.3g}, "
                  f"threshold {r['threshold']:.4g}, broken {r['broken']}, fails {r['fails'] or '-'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
