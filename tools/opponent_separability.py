"""How well can anything tell the Push training opponents apart from one episode? An upper-bound check for
phi and for the nearest-known-opponent readout.

Plays ``--episodes`` episodes against the four training defenders (drawn uniformly, as in training) with a
given ego, and cross-validates classifiers (scikit-learn) that predict the defender from
  - the ego's whole observation history, raw (what phi reads),
  - the defender's action sequence (what d2's joint-action tables count),
  - features of the defender's motion computed from that history by hand: per step, the cosine between the
    defender's displacement and the directions to the target and to the attacker (the defender's rule picks
    one of the two by the attacker's distance to the target, which is the third feature).
Generic classifiers near chance (1/4) on the raw history but well above it on the motion features say the
information is in the episode but takes an encoder that finds it.

    python tools/opponent_separability.py --ego shipped --out results/push_separability
    python tools/opponent_separability.py --ego random  --out results/push_separability

Writes <out>/<ego>.json with the config and the accuracies.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from mpr_ros.encoder import PhiStepper  # noqa: E402
from mpr_ros.envs.push import PushConfig  # noqa: E402
from mpr_ros.learners.dqn import Actor  # noqa: E402
from mpr_ros.policy import SHIPPED_CHECKPOINT, load_learner  # noqa: E402
from mpr_ros.simulation import Simulation  # noqa: E402


def play(ego: str, episodes: int, epsilon: float, seed: int):
    sim = Simulation("push", "train", seed)
    rng = np.random.default_rng(seed)
    actor = stepper = None
    if ego == "shipped":
        learner, _ = load_learner(SHIPPED_CHECKPOINT)
        actor, stepper = Actor(learner), PhiStepper(learner.phi)
    obs_hist, opp_hist, labels = [], [], []
    for _ in range(episodes):
        _, label, obs = sim.start_episode()
        state, history, opp = None, [obs], []
        for _ in range(sim.episode_length):
            if actor is None:
                action = int(rng.integers(0, sim.spec.num_actions))
            else:
                z, state = stepper.step(np.asarray(obs, np.float32), state)
                action = actor.act(obs, z, epsilon, rng)
            obs, (_, b), _, _ = sim.step(action)
            history.append(obs)
            opp.append(b)
        obs_hist.append(np.concatenate(history))
        opp_hist.append(np.eye(sim.spec.num_actions)[opp].reshape(-1))
        labels.append(label)
    return np.array(obs_hist), np.array(opp_hist), np.array(labels)


def motion_features(obs_hist: np.ndarray, obs_dim: int = 6) -> np.ndarray:
    """Per step: cos(defender displacement, to target), cos(.., to attacker), attacker-target distance."""
    o = obs_hist.reshape(len(obs_hist), -1, obs_dim)
    target_rel, defender_rel = o[:, :, 0:2], o[:, :, 2:4]  # both relative to the attacker
    defender = defender_rel - target_rel  # relative to the target
    attacker = -target_rel
    moved = np.diff(defender, axis=1)

    def cos(a, b):
        return (a * b).sum(-1) / (np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1) + 1e-9)
    return np.concatenate([cos(moved, -defender[:, :-1]), cos(moved, (attacker - defender)[:, :-1]),
                           np.linalg.norm(attacker[:, :-1], axis=-1)], axis=1)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ego", choices=("shipped", "random"), default="shipped",
                   help="the shipped checkpoint's DQN (epsilon-greedy) or a uniformly random ego")
    p.add_argument("--episodes", type=int, default=1600)
    p.add_argument("--epsilon", type=float, default=0.1, help="exploration of the shipped ego")
    p.add_argument("--folds", type=int, default=4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    if args.episodes < 4 * args.folds:
        p.error("--episodes must be at least 4 x --folds")
    from sklearn.ensemble import HistGradientBoostingClassifier
    from sklearn.linear_model import LogisticRegression
    from sklearn.model_selection import StratifiedKFold, cross_val_score

    obs, opp, labels = play(args.ego, args.episodes, args.epsilon, args.seed)
    cv = StratifiedKFold(args.folds, shuffle=True, random_state=args.seed)
    result = {"config": vars(args) | {"out": str(args.out), "defender_start": PushConfig().defender_start},
              "chance": 1 / len(set(labels)),
              "episodes_per_label": {k: int(v) for k, v in zip(*np.unique(labels, return_counts=True))}}
    for name, X in (("observation_history", obs), ("opponent_actions", opp),
                    ("defender_motion_features", motion_features(obs))):
        for clf_name, clf in (("logistic_regression", LogisticRegression(max_iter=3000)),
                              ("gradient_boosting", HistGradientBoostingClassifier(random_state=args.seed))):
            acc = cross_val_score(clf, X, labels, cv=cv)
            result[f"{name}/{clf_name}"] = {"mean": round(float(acc.mean()), 4),
                                            "folds": [round(float(a), 4) for a in acc]}
            print(f"{args.ego} ego, {name:24s} {clf_name:20s} accuracy {acc.mean():.3f} "
                  f"(chance {result['chance']:.2f})", flush=True)
        extremes = np.isin(labels, ["d=0.1", "d=1"])
        acc = cross_val_score(HistGradientBoostingClassifier(random_state=args.seed), X[extremes],
                              labels[extremes], cv=cv)
        key = f"{name}/gradient_boosting/d=0.1_vs_d=1"
        result[key] = {"mean": round(float(acc.mean()), 4), "chance": 0.5}
        print(f"{args.ego} ego, {name:24s} d=0.1 vs d=1 only     accuracy {acc.mean():.3f} (chance 0.50)",
              flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{args.ego}.json").write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
