"""Offline training of Keep's phi from bags, over seeds: the rank correlation of representation distances with
the sliced-Wasserstein d2 before and after (issue 12, part 4).

Per seed: a bag of ``--episodes`` random-keeper episodes against the 4 training pullers, from the simulator
core simulator_bridge steps and written in the topic contract's layout (test/test_fit_keep.py's keep_bag);
an untrained PPO+MPR-NoRS Keep checkpoint of that seed as the start (keep_study_checkpoint); then
``trainer_node --bags BAG --env keep --checkpoint START --epochs E --seed S`` (fit_from_bags).

    python tools/keep_offline_fit.py --seeds 0-9 --epochs 100     # writes results/keep_offline/

Writes results/keep_offline/summary.csv (one row per seed) and summary.json (the settings, per-seed rows and
mean / std / min / max of each column).
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "test")]

OUT = REPO / "results" / "keep_offline"


def seeds_of(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def one_seed(seed: int, episodes: int, epochs: int) -> dict:
    import torch

    from mpr_ros.fit import FitConfig
    from mpr_ros.checkpoint import load_checkpoint
    from mpr_ros.nodes.bag_training import fit_from_bags
    from test_fit_keep import keep_bag, keep_study_checkpoint

    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        bag = keep_bag(tmp / "bag", "train", episodes, seed=seed)
        start = keep_study_checkpoint(tmp / "start.safetensors", seed=seed)
        report = fit_from_bags([bag], tmp / "phi.safetensors", FitConfig(epochs=epochs, seed=seed),
                               start=load_checkpoint(start), env="keep", log=lambda line: None)
    d2 = np.asarray(report["d2"]["matrix"])
    return {"seed": seed, "episodes": episodes, "epochs": epochs,
            "correlation_before": round(report["correlations"][0], 4),
            "correlation_after": round(report["correlations"][-1], 4),
            "eval_loss_before": round(report["eval_losses"][0], 6),
            "eval_loss_after": round(report["eval_losses"][-1], 6),
            "d2_min_off_diagonal": round(float(d2[~np.eye(len(d2), dtype=bool)].min()), 4),
            "d2_max": round(float(d2.max()), 4), "fit_s": round(report["fit_s"], 1)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", default="0-9")
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--epochs", type=int, default=100)
    p.add_argument("--out", default=str(OUT))
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for seed in seeds_of(args.seeds):
        rows.append(one_seed(seed, args.episodes, args.epochs))
        print(json.dumps(rows[-1]), flush=True)
    with open(out / "summary.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    stats = {}
    for key in rows[0]:
        if key in ("seed", "episodes", "epochs"):
            continue
        x = np.array([r[key] for r in rows], dtype=float)
        std = float(x.std(ddof=1)) if len(x) > 1 else 0.0
        stats[key] = {"mean": round(float(x.mean()), 4), "std": round(std, 4),
                      "min": round(float(x.min()), 4), "max": round(float(x.max()), 4)}
    given = argv if argv is not None else sys.argv[1:]
    where = Path(args.out).absolute()
    summary = {"command": "python tools/keep_offline_fit.py " + " ".join(given),
               "settings": vars(args) | {"out": str(where.relative_to(REPO)) if where.is_relative_to(REPO)
                                         else args.out},
               "rows": rows, "stats": stats}
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps(stats, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
