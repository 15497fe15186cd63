"""The thresholds of the learning and readout tests are the measured ones: summary.csv is what
tools/test_distributions.py computes from the committed per-seed files, every statistic has a metric that a
broken method fails, and every threshold rests on 10 or more seeds."""
import csv
import sys
from pathlib import Path

import pytest
from thresholds import SUMMARY

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tools"))
import test_distributions  # noqa: E402


def committed():
    with open(SUMMARY, newline="") as f:
        return list(csv.DictReader(f))


def test_summary_is_recomputed_from_the_per_seed_files():
    rows = test_distributions.summarize(SUMMARY.parent)
    assert [(r["stat"], r["metric"]) for r in rows] == [(r["stat"], r["metric"]) for r in committed()]
    for want, got in zip(rows, committed()):
        for key, value in want.items():
            if isinstance(value, (float, int)) and not isinstance(value, bool):
                assert float(got[key]) == pytest.approx(value, abs=1e-6, nan_ok=True), (want["stat"], key)
            else:
                assert got[key] == str(value), (want["stat"], want["metric"], key)


def test_every_broken_method_fails_an_asserted_metric():
    rows = committed()
    assert {r["stat"] for r in rows} == set(test_distributions.STATS)
    for stat, (_, _, variants, asserted, _) in test_distributions.STATS.items():
        if not asserted:  # reported only
            continue
        failed = {v for r in rows if r["stat"] == stat and r["asserted"] == "True"
                  for v in r["fails"].split(";")}
        assert set(variants[1:]) <= failed, (stat, set(variants[1:]) - failed)


def test_thresholds_rest_on_ten_or_more_seeds():
    for r in committed():
        assert int(r["n"]) >= 10, (r["stat"], r["metric"], r["n"])
