"""The nearest-known-opponent readout of a Push checkpoint, in process (the graph publishes the same
readings, test_graph.py holds the two equal): against the unseen d = 0.5 and against the training defenders.

    python tools/push_readouts.py --out results/readouts/shipped.json          # the shipped checkpoint
    python tools/push_readouts.py --checkpoint CKPT --out results/readouts/offline.json --seed 0

Writes a JSON file with the config (checkpoint, its sha256, seed, episodes) and: the readouts against d = 0.5
({label: episodes}), how many read d = 0.3 or d = 0.75, the confusion table over the training defenders
({true: {readout: episodes}}) and its balanced accuracy (chance 0.25). The readout of an episode is the
majority over its last 10 steps, as the launcher prints it.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(REPO), str(REPO / "test")]  # test/readouts.py: the statistics the tests assert

import torch  # noqa: E402

from mpr_ros.policy import SHIPPED_CHECKPOINT, load_learner  # noqa: E402
from readouts import push_readout_stats  # noqa: E402


def readouts(checkpoint: Path, seed: int, episodes: int) -> dict:
    torch.set_num_threads(1)  # as encoder_node runs phi
    learner, meta = load_learner(checkpoint)
    stats = push_readout_stats(learner, meta, seed, episodes)
    path = checkpoint.resolve()
    return {
        "config": {"checkpoint": str(path.relative_to(REPO) if path.is_relative_to(REPO) else path),
                   "sha256": hashlib.sha256(checkpoint.read_bytes()).hexdigest(), "seed": seed,
                   "test_episodes": episodes, "train_episodes": 2 * episodes, "window": 10},
        "test_readouts": stats["test_readouts"],
        "neighbour_readouts": stats["neighbour_readouts"],
        "train_confusion": stats["train_confusion"],
        "balanced_accuracy": round(stats["balanced_accuracy"], 4),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", type=Path, default=SHIPPED_CHECKPOINT)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--episodes", type=int, default=200, help="against d = 0.5 (twice as many: training)")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error(f"--episodes must be >= 1, got {args.episodes}")
    if not args.checkpoint.is_file():
        ap.error(f"--checkpoint {args.checkpoint} is not a file")
    result = readouts(args.checkpoint, args.seed, args.episodes)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_name(f".{args.out.name}.tmp")
    tmp.write_text(json.dumps(result, indent=1) + "\n")
    tmp.replace(args.out)
    print(json.dumps({k: v for k, v in result.items() if k != "config"}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
