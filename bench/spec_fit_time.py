"""Offline fit time on the shipped 200-episode Push bag (bags/push_sampling), this checkout against a peer
checkout (default: the ``main`` branch, exported with ``git archive`` into a temporary folder), in one run.

Each run is the whole command ``python -m mpr_ros.nodes.trainer_node --bags bags/push_sampling --output OUT
--epochs E`` (default start: the shipped checkpoint; this checkout reads the env from the bag's spec, the
peer from its ``--env push`` default), A and B in turn, pairs ordered A B, B A, A B, ..., with the same
interpreter and the same bag. Figures: whole-process wall seconds and the fit's own seconds (``fit_s`` of
the report JSON), medians, and the ratio A/B pair by pair (its median). Goal: <= 1.2.

Usage: python bench/spec_fit_time.py [--peer-ref main | --peer DIR] [--runs 5] [--epochs 20]
           [--out results/bench_spec_fit_time.csv]
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from results_csv import append_rows  # bench/, this script's folder

REPO = Path(__file__).resolve().parents[1]
BAG = REPO / "bags" / "push_sampling"


def export(ref: str, into: Path) -> Path:
    """The tree of ``ref`` (a commit or branch of this repository) written into ``into``."""
    archive = subprocess.run(["git", "-C", str(REPO), "archive", ref], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return into


def run_once(checkout: Path, out: Path, epochs: int) -> tuple[float, float]:
    """(wall s of the whole trainer_node process, the fit's own s from its report)."""
    env = dict(os.environ, PYTHONPATH=str(checkout))
    cmd = [sys.executable, "-m", "mpr_ros.nodes.trainer_node", "--bags", str(BAG), "--output", str(out),
           "--epochs", str(epochs)]
    t0 = time.perf_counter()
    done = subprocess.run(cmd, cwd=checkout, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} (in {checkout}) failed:\n{done.stderr[-2000:]}")
    return wall, json.loads(out.with_suffix(".json").read_text())["fit_s"]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--peer-ref", default="main", help="git ref of the peer (default main)")
    p.add_argument("--peer", type=Path, help="a peer checkout folder instead of --peer-ref")
    p.add_argument("--runs", type=int, default=5, help="counted runs of each (after one warm-up pair)")
    p.add_argument("--epochs", type=int, default=20, help="trainer_node --epochs (its default: 20)")
    p.add_argument("--out", type=Path, help="append the figures to this CSV")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        peer = args.peer
        if peer is None:
            (tmp / "peer").mkdir()
            peer = export(args.peer_ref, (tmp / "peer").resolve())
        walls = {"this": [], "peer": []}
        fits = {"this": [], "peer": []}
        for i in range(args.runs + 1):
            # A B, then B A: a machine that speeds up or slows down within a pair favours neither
            order = (("this", REPO), ("peer", peer))
            for name, checkout in order if i % 2 else order[::-1]:
                wall, fit_s = run_once(checkout, tmp / f"{name}_{i}.safetensors", args.epochs)
                if i:  # the first pair warms the file cache and the interpreter's bytecode
                    walls[name].append(wall)
                    fits[name].append(fit_s)
            if i:
                print(f"  pair {i}: wall {walls['this'][-1]:.2f} / {walls['peer'][-1]:.2f} s, fit "
                      f"{fits['this'][-1]:.2f} / {fits['peer'][-1]:.2f} s", flush=True)
    wall_ratio = np.median(np.asarray(walls["this"]) / np.asarray(walls["peer"]))
    fit_ratio = np.median(np.asarray(fits["this"]) / np.asarray(fits["peer"]))
    peer_name = str(args.peer) if args.peer else args.peer_ref
    print(f"trainer_node --bags {BAG.relative_to(REPO)} --epochs {args.epochs}, {args.runs} runs each, "
          f"this checkout (A) against {peer_name} (B)")
    for name in ("this", "peer"):
        print(f"  {name:>4}: wall median {np.median(walls[name]):6.2f} s (min {min(walls[name]):.2f}, max "
              f"{max(walls[name]):.2f}); fit median {np.median(fits[name]):6.2f} s")
    print(f"  ratio A/B (median of pairs): wall {wall_ratio:.3f}, fit {fit_ratio:.3f} (goal <= 1.2)")
    if args.out:
        command = f"python bench/spec_fit_time.py --runs {args.runs} --epochs {args.epochs} " + (
            f"--peer {args.peer}" if args.peer else f"--peer-ref {args.peer_ref}")
        append_rows(args.out, [{"epochs": args.epochs, "runs": args.runs, "peer": peer_name,
                                "this_wall_median_s": float(np.median(walls["this"])),
                                "peer_wall_median_s": float(np.median(walls["peer"])),
                                "this_fit_median_s": float(np.median(fits["this"])),
                                "peer_fit_median_s": float(np.median(fits["peer"])),
                                "wall_ratio_median": float(wall_ratio), "fit_ratio_median": float(fit_ratio),
                                "command": command}])
    return 0


if __name__ == "__main__":
    sys.exit(main())
