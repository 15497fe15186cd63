"""Thresholds of the suite's learning and readout tests, read from the distributions measured over many
seeds (results/test_distributions/summary.csv, written by tools/test_distributions.py): one trajectory
differs between CPUs, so no threshold is read off a single run."""
import csv
from pathlib import Path

SUMMARY = Path(__file__).resolve().parents[1] / "results" / "test_distributions" / "summary.csv"


def threshold(stat: str, metric: str) -> float:
    """The measured threshold for ``metric`` of ``stat``: a correct implementation's statistic is at least
    this with probability about 0.99997 (mean - 4 std of its distribution over seeds)."""
    with open(SUMMARY, newline="") as f:
        for row in csv.DictReader(f):
            if row["stat"] == stat and row["metric"] == metric and row["asserted"] == "True":
                return float(row["threshold"])
    raise KeyError(f"{SUMMARY} has no asserted threshold for {stat}.{metric}: run "
                   f"tools/test_distributions.py --stat {stat}")
