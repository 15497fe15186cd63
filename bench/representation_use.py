"""Does the policy use phi's representation, or what an oracle is told? Each phi or oracle run's checkpoint of
a Push or Keep study is played against its test opponents twice: as trained, and with the representation held
at the mean of its training opponents' reference representations (an oracle: at the mean of what it is told of
them), the same input every step of every episode: no opponent information.
Also against the training opponents. Greedy actions (Keep: the mean); the same opponents and starts for both.
Push's test opponent is the unseen d = 0.5 defender, Keep's a new random puller per episode. Plain runs (no
representation, nothing told) are played once under the same protocol, their frozen columns left empty, as the
peer the frozen returns are read against.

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
from mpr_ros.checkpoint import load_checkpoint  # noqa: E402
from mpr_ros.envs import keep, push  # noqa: E402
from mpr_ros.learners.dqn import DQN, DQNConfig  # noqa: E402
from mpr_ros.learners.ppo import PPO, PPOConfig  # noqa: E402
from mpr_ros.methods import get_method  # noqa: E402
from mpr_ros.policy import load_learner  # noqa: E402
from mpr_ros.studies import keep as keep_study, push as push_study  # noqa: E402


class FrozenRepresentation:
    """A learner that acts on one fixed representation (or told vector) in place of the one it gets."""

    def __init__(self, learner, z):
        self.learner, self.z = learner, torch.as_tensor(np.asarray(z, np.float32))

    def act(self, obs, z, *args):
        return self.learner.act(obs, self.z.expand(len(obs), -1), *args)

    def __getattr__(self, name):
        return getattr(self.learner, name)


def load(path: Path, env_name: str):
    """(learner, metadata, the frozen input: the mean of the training opponents' references or told
    vectors, None for a plain run). The graph's loader refuses an oracle, so it is built here."""
    tensors, meta = load_checkpoint(path)
    method = get_method(meta["method"])
    if method.oracle:
        told_dim = len(meta["told_labels"])
        if env_name == "push":
            learner = DQN(push.OBS_DIM, push.NUM_ACTIONS, push.NUM_ACTIONS, method,
                          DQNConfig.from_dict(meta["dqn"]), told_dim)
            told = push_study.told_d(np.array(push.TRAIN_THRESHOLDS))
        else:
            learner = PPO(keep.OBS_DIM, keep.ACTION_DIM, keep.ACTION_DIM, meta["action_bound"], method,
                          PPOConfig.from_dict(meta["ppo"]), told_dim)
            told = keep_study.told_pullers(np.array(keep.TRAIN_OPPONENTS))
        learner.load_state_dict(tensors)
        return learner, meta, told.mean(axis=0)
    learner, meta = load_learner(path, env_name)
    if learner.phi is None:
        return learner, meta, None
    return learner, meta, np.mean(meta["reference_representations"], axis=0)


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
    checkpoints = sorted(args.study.glob("runs/*/seed_*/checkpoint.safetensors"))
    if not checkpoints:
        parser.error(f"no runs/*/seed_*/checkpoint.safetensors under {args.study} (weights are not "
                     f"committed: run the study on this machine first)")
    rows = {}
    for ckpt in checkpoints:
        learner, meta, frozen_input = load(ckpt, args.env)
        played = [learner] if frozen_input is None else [learner, FrozenRepresentation(learner, frozen_input)]
        returns = [[round(mean_return(args.env, ln, opp, args.seed), 3) for ln in played]
                   for opp in (test, train)]
        row = [meta["method"], meta["seed"], *[x for r in returns for x in r + [""] * (2 - len(r))]]
        print(f"{row[0]:>13} seed {row[1]}: test {row[2]:.2f} (frozen z {row[3]}), "
              f"train {row[4]:.2f} (frozen z {row[5]})")
        rows[row[0], int(row[1])] = row
    if args.out:
        # a study's runs finish over sessions and machines, and weights are not committed: the rows of runs
        # played before, whose checkpoints are not here, stay
        if Path(args.out).exists():
            with open(args.out, newline="") as f:
                for old in list(csv.reader(f))[1:]:
                    if (old[0], int(old[1])) not in rows:
                        print(f"{old[0]:>13} seed {old[1]}: kept from {args.out} (no checkpoint here)")
                        rows[old[0], int(old[1])] = old
        with open(args.out, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["method", "seed", "test", "test_frozen_z", "train", "train_frozen_z"])
            w.writerows(rows[k] for k in sorted(rows))


if __name__ == "__main__":
    main()
