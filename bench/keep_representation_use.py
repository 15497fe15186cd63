"""Does the Keep policy use phi's representation? Each phi run's checkpoint is played against random test
opponents twice: as trained, and with the representation held at the mean of its training opponents'
reference representations (the same input every step of every episode: no opponent information). Also
against the training opponents. Greedy (mean) actions; the same opponents and starts for both.

Usage: python bench/keep_representation_use.py [--study results/keep] [--episodes 500]
       [--out results/keep_representation_use.csv]
"""
import argparse
import csv
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from mpr_ros.envs import keep  # noqa: E402
from mpr_ros.policy import load_learner  # noqa: E402
from mpr_ros.studies.keep import rollout  # noqa: E402


class FrozenRepresentation:
    """A learner whose phi outputs one fixed representation."""

    def __init__(self, learner, z):
        self.learner, self.z = learner, torch.as_tensor(np.asarray(z, np.float32))

    def encode_step(self, obs, state):
        return self.z.expand(len(obs), -1), None

    def __getattr__(self, name):
        return getattr(self.learner, name)


def mean_return(learner, opponents, seed):
    n = len(opponents)
    env = keep.KeepBatch(n, seed=seed)
    return float(rollout(env, learner, opponents, np.zeros(n, int), np.random.default_rng(seed), True)
                 .returns.mean())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--study", type=Path, default=Path("results/keep"))
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--out")
    args = parser.parse_args()
    test = keep.sample_test_opponents(args.episodes, np.random.default_rng(args.seed))
    train = np.resize(np.array(keep.TRAIN_OPPONENTS), (args.episodes, 3))
    rows = []
    for ckpt in sorted(args.study.glob("runs/*/seed_*/checkpoint.safetensors")):
        learner, meta = load_learner(ckpt, "keep")
        if learner.phi is None:
            continue
        frozen = FrozenRepresentation(learner, np.mean(meta["reference_representations"], axis=0))
        returns = [round(mean_return(ln, opp, args.seed), 3)
                   for opp in (test, train) for ln in (learner, frozen)]
        row = [meta["method"], meta["seed"], *returns]
        print(f"{row[0]:>13} seed {row[1]}: test {row[2]:.2f} (frozen z {row[3]:.2f}), "
              f"train {row[4]:.2f} (frozen z {row[5]:.2f})")
        rows.append(row)
    if args.out:
        with open(args.out, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["method", "seed", "test", "test_frozen_z", "train", "train_frozen_z"])
            w.writerows(rows)


if __name__ == "__main__":
    main()
