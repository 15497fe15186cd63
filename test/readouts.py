"""The readout statistics the graph and recorder tests assert, computed in process (test_graph holds the
graph's nearest_opponent stream equal to it, reading by reading). tools/test_distributions.py measures their
distributions with these same functions."""
from collections import Counter

import numpy as np

from mpr_ros.policy import episode_readouts, readings_in_process
from mpr_ros.simulation import Simulation

NEIGHBOURS = ("d=0.3", "d=0.75")  # the training defenders nearest the unseen d = 0.5


def push_readout_stats(learner, meta, seed: int, episodes: int = 200) -> dict:
    """Against d = 0.5 (``episodes`` episodes), how many read as d = 0.3 or d = 0.75; against the training
    defenders (twice as many episodes), the balanced accuracy: the mean over defenders of the share of its
    episodes whose readout names it (a constant readout scores 0.25)."""
    _, test = readings_in_process(learner, meta, Simulation("push", "test", seed), episodes)
    names, train = readings_in_process(learner, meta, Simulation("push", "train", seed), 2 * episodes)
    test_readouts, train_readouts = episode_readouts(test), episode_readouts(train)
    recall = [np.mean([r == n for r, n in zip(train_readouts, names) if n == label])
              for label in sorted(set(names))]
    return {"neighbour_readouts": sum(r in NEIGHBOURS for r in test_readouts),
            "balanced_accuracy": float(np.mean(recall)),
            "most_common_test_readout_share": Counter(test_readouts).most_common(1)[0][1] / episodes}
