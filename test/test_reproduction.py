"""The reproduction report (tools/reproduction_report.py): its committed tables are what the committed runs
give, and its statistics do what docs/reproduction.md says they do."""
from __future__ import annotations

import csv
import json
import sys

import numpy as np
import pytest

from conftest import REPO

sys.path.insert(0, str(REPO / "tools"))
import reproduction_report as report  # noqa: E402

RESULTS = REPO / "results"
COMMITTED = sorted((RESULTS / "reproduction").glob("*.csv"))


def _as_csv(rows: list[dict]) -> list[dict]:
    return [{c: "" if r.get(c, "") == "" else str(r[c]) for c in report.COLUMNS} for r in rows]


def test_every_table_is_committed():
    assert {p.stem for p in COMMITTED} == set(report.TABLES)


@pytest.mark.parametrize("path", COMMITTED, ids=lambda p: p.stem)
def test_committed_table_is_what_the_runs_give(path):
    with open(path, newline="") as f:
        committed = list(csv.DictReader(f))
    assert _as_csv(report.table(RESULTS, path.stem)) == committed


def _study(root, study: str, method: str, returns: list[float]) -> None:
    for seed, r in enumerate(returns):
        folder = root / study / "runs" / method / f"seed_{seed}"
        folder.mkdir(parents=True)
        (folder / "result.json").write_text(json.dumps({"method": method, "seed": seed,
                                                        "final_test_return": r}))


def _fake_push(root, mpr: list[float], oracle: list[float]) -> list[float]:
    rng = np.random.default_rng(0)
    plain = list(-10 + 0.3 * rng.standard_normal(5))
    _study(root, "push", "dqn", plain)
    _study(root, "push_oracle", "dqn+oracle", oracle)
    _study(root, "push", "dqn+mpr-nors", mpr)
    (root / "push_baselines.csv").write_text((RESULTS / "push_baselines.csv").read_text())
    return plain


def _row(rows, label):
    return next(r for r in rows if r["label"] == label)


def test_captured_fraction_is_one_for_a_method_as_good_as_the_oracle_and_zero_for_one_as_plain(tmp_path):
    rng = np.random.default_rng(1)
    oracle = list(-5 + 0.3 * rng.standard_normal(5))
    plain = _fake_push(tmp_path, oracle, oracle)
    rows = report.table(tmp_path, "push")
    captured = _row(rows, "captured by dqn+mpr-nors")
    assert captured["mean"] == pytest.approx(1.0)
    assert captured["ci_low"] < 1.0 < captured["ci_high"]

    broken = tmp_path / "broken"
    _fake_push(broken, plain, oracle)  # an MPR that learned nothing: exactly plain's returns
    captured = _row(report.table(broken, "push"), "captured by dqn+mpr-nors")
    assert captured["mean"] == pytest.approx(0.0, abs=1e-4)
    assert captured["ci_high"] < 0.5


def test_an_unresolved_oracle_gain_gives_no_fraction(tmp_path):
    rng = np.random.default_rng(2)
    plain = _fake_push(tmp_path, list(-10 + rng.standard_normal(5)), [])
    _study(tmp_path, "push_oracle", "dqn+oracle", [p + 0.01 * (-1) ** k for k, p in enumerate(plain)])
    rows = report.table(tmp_path, "push")
    gain = _row(rows, "oracle - plain")
    assert gain["ci_low"] < 0 < gain["ci_high"]
    captured = _row(rows, "captured by dqn+mpr-nors")
    assert captured["note"] == "gain not resolved" and "mean" not in captured


def test_interval_covers_the_mean_of_normal_samples_about_95_percent_of_the_time():
    rng = np.random.default_rng(3)
    hits = 0
    trials = 200
    for k in range(trials):
        x = rng.standard_normal(10)
        low, high = report.interval((x,), report._mean, k)
        hits += low <= 0.0 <= high
    # the percentile bootstrap undercovers at n = 10 (about 0.9); a broken interval gives far less or 1.0
    assert 0.8 <= hits / trials < 1.0


def test_runs_not_yet_done_are_listed_as_not_run(tmp_path):
    _fake_push(tmp_path, [-9.0, -9.5], [-5.0, -5.5])
    rows = report.table(tmp_path, "push")
    not_run = _row(rows, "dqn+mpr-rs")
    assert not_run["seeds"] == 0 and "mean" not in not_run
