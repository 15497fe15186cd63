"""Does the policy use phi's representation? Each phi run's checkpoint of a Push or Keep study is played
against its test opponents twice: as trained, and with the representation held at the mean of its training
opponents' reference representations (the same input every step of every episode: no opponent information).
Also against the training opponents. Greedy actions (Keep: the mean); the same opponents and starts for both.
Push's test opponent is the unseen d = 0.5 defender, Keep's a new random puller per episode.

Usage: python bench/representation_use.py [--env keep] [--study results/keep] [--episodes 500]
       [--out results/keep_representation_use.csv]
       python bench/representation_use.py --env push --study results/push_200k
       --out results/push_representation_use.csv
"""
import argparse
import csv
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from mpr_ros.envs import keep, push  # noqa: E402
from mpr_ros.policy import load_learner  # noqa: E402
from mpr_ros.studies import keep as keep_study, push as push_study  # noqa: E402


class FrozenRepresentation:
    """A learner whose phi outputs one fixed representation."""

    def __init__(self, learner, z):
        self.learner, self.z = learner, torch.as_tensor(np.asarray(z, np.float32))

    def encode_step(self, obs, state):
        return self.z.expand(len(obs), -1), None

    def __getattr__(self, name):
        return getattr(self.learner, name)


def mean_return(env_name, learner, opponents, seed):
    n = len(opponents)
    rng = np.random.default_rng(seed)
    if env_name == "push":
        env = push.PushBatch(n, seed=seed)
        played = push_study.rollout(env, learner, opponents, np.zeros(n, int), 0.0, rng)
    else:
        env = keep.KeepBatch(n, seed=seed)
        played = keep_study.rollout(env, learner, opponents, np.zeros(n, int), rng, True)
    return float(played.returns.mean())


def opponents(env_name, episodes, seed):
    """(test opponents, training opponents), one per episode."""
    if env_name == "push":
        return (np.full(episodes, push.TEST_THRESHOLD),
                np.resize(np.array(push.TRAIN_THRESHOLDS), episodes))
    return (keep.sample_test_opponents(episodes, np.random.default_rng(seed)),
            np.resize(np.array(keep.TRAIN_OPPONENTS), (episodes, 3)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", choices=("push", "keep"), default="keep")
    parser.add_argument("--study", type=Path, default=Path("results/keep"))
    parser.add_argument("--episodes", type=int, default=500)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--out")
    args = parser.parse_args()
    test, train = opponents(args.env, args.episodes, args.seed)
    rows = []
    checkpoints = sorted(args.study.glob("runs/*/seed_*/checkpoint.safetensors"))
    if not checkpoints:
        parser.error(f"no runs/*/seed_*/checkpoint.safetensors under {args.study} (weights are not "
                     f"committed: run the study on this machine first)")
    for ckpt in checkpoints:
        learner, meta = load_learner(ckpt, args.env)
        if learner.phi is None:
            continue
        frozen = FrozenRepresentation(learner, np.mean(meta["reference_representations"], axis=0))
        returns = [round(mean_return(args.env, ln, opp, args.seed), 3)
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
