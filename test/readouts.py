"""The readout statistics the graph and recorder tests assert, computed in process (test_graph holds the
graph's nearest_opponent stream equal to it, reading by reading). tools/test_distributions.py measures their
distributions and tools/push_readouts.py writes the README's figures with this same function."""
from mpr_ros.policy import readout_report
from mpr_ros.simulation import Simulation

NEIGHBOURS = ("d=0.3", "d=0.75")  # the training defenders nearest the unseen d = 0.5


def push_readout_stats(learner, meta, seed: int, episodes: int = 200) -> dict:
    """policy.readout_report against d = 0.5 (``episodes`` episodes) and the training defenders (twice as
    many), seeded by ``seed``, with ``neighbour_readouts``: the d = 0.5 episodes read as d = 0.3 or d = 0.75,
    and ``most_common_test_readout_share``."""
    test, train = Simulation("push", "test", seed), Simulation("push", "train", seed)
    report = readout_report(learner, meta, test, train, episodes)
    readouts = report["test_readouts"]
    return {**report, "neighbour_readouts": sum(readouts.get(label, 0) for label in NEIGHBOURS),
            "most_common_test_readout_share": max(readouts.values()) / episodes}
