"""What knowing the opponent is worth, and how much of it MPR captures: the tables and curves of
docs/reproduction.md.

    python tools/reproduction_report.py [--results results] [--out results/reproduction]

One table per study (TABLES): plain RL, the oracle (told the opponent), MPR-NoRS, MPR-RS, the best other
learned baseline, ablations, and the best policy that is not learned. Each learned row is the mean final test
return over its seeds with a 95% percentile bootstrap interval (scipy.stats.bootstrap, 10,000 resamples of
the seeds, seeded). The oracle's gain (oracle - plain) and each MPR row's captured fraction
(MPR - plain) / (oracle - plain) resample each method's seeds independently; a fraction is left out
("gain not resolved") where the gain's interval reaches 0, since a ratio over a denominator that may be zero
has no interval. Rows whose study folder has no finished run yet are listed as not run.

Writes <table>.csv (one row per line of the table) and <table>_curves.png (mean test curves, the oracle
dashed, the fixed policy dotted) into --out. test/test_reproduction.py recomputes the CSVs.
"""
from __future__ import annotations

import argparse
import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import stats

from mpr_ros.studies.folders import write_csv

RESAMPLES = 10_000
CONFIDENCE = 0.95


@dataclass(frozen=True)
class Row:
    role: str
    """plain, oracle, mpr (a captured fraction is computed), baseline, or ablation (a fraction too)."""
    label: str
    study: str
    """Folder under --results."""
    method: str


@dataclass(frozen=True)
class Fixed:
    """The best policy that is not learned, read from a baseline CSV."""
    label: str
    csv: str
    match: dict
    column: str


TABLES: dict[str, tuple[list[Row], Fixed]] = {
    "push": ([
        Row("plain", "dqn", "push", "dqn"),
        Row("oracle", "dqn+oracle", "push_oracle", "dqn+oracle"),
        Row("mpr", "dqn+mpr-nors", "push", "dqn+mpr-nors"),
        Row("mpr", "dqn+mpr-rs", "push", "dqn+mpr-rs"),
        Row("baseline", "dpiqn", "push", "dpiqn"),
        Row("baseline", "dqn+triplet", "push", "dqn+triplet"),
        Row("baseline", "dqn, rerun beside the oracle", "push_oracle", "dqn"),
        Row("ablation", "dqn+mpr-nors, d2 normalised", "push_d2max", "dqn+mpr-nors"),
        Row("ablation", "dqn+mpr-nors, z layer-normalised", "push_z_layernorm", "dqn+mpr-nors"),
    ], Fixed("scripted: head for the target and brake", "push_baselines.csv",
             {"defender_start": "target", "d": "0.5"}, "head_for_target")),
    "push_200k": ([
        Row("plain", "dqn", "push_200k_oracle", "dqn"),
        Row("oracle", "dqn+oracle", "push_200k_oracle", "dqn+oracle"),
        Row("mpr", "dqn+mpr-nors", "push_200k", "dqn+mpr-nors"),
        Row("mpr", "dqn+mpr-rs", "push_200k", "dqn+mpr-rs"),
        Row("baseline", "dpiqn", "push_200k", "dpiqn"),
    ], Fixed("scripted: head for the target and brake", "push_baselines.csv",
             {"defender_start": "target", "d": "0.5"}, "head_for_target")),
    "keep": ([
        Row("plain", "ppo", "keep", "ppo"),
        Row("oracle", "ppo+oracle", "keep_oracle", "ppo+oracle"),
        Row("mpr", "ppo+mpr-nors", "keep", "ppo+mpr-nors"),
        Row("mpr", "ppo+mpr-rs", "keep", "ppo+mpr-rs"),
        Row("baseline", "ppo+actpred", "keep", "ppo+actpred"),
        Row("baseline", "ppo+triplet", "keep", "ppo+triplet"),
        Row("ablation", "ppo+mpr-nors, d2 normalised", "keep_d2max", "ppo+mpr-nors"),
    ], Fixed("feedback law, memoryless", "keep_baselines.csv", {"mass": "0.1"}, "feedback")),
    "football": ([
        Row("plain", "ppo", "football_v2", "ppo"),
        Row("oracle", "ppo+oracle", "football_oracle", "ppo+oracle"),
        Row("mpr", "ppo+mpr-nors", "football_v2", "ppo+mpr-nors"),
        Row("mpr", "ppo+mpr-rs", "football_v2", "ppo+mpr-rs"),
        Row("baseline", "ppo+actpred", "football_v2", "ppo+actpred"),
        Row("baseline", "ppo+triplet", "football_v2", "ppo+triplet"),
    ], Fixed("fixed: stands still (idle)", "football_baselines.csv",
             {"pool": "v2", "goalkeeper": "idle", "shooters": "pi_3..pi_9"}, "reward_per_episode")),
    "football_keep_schedule": ([
        Row("plain", "ppo", "football_oracle_more_updates", "ppo"),
        Row("oracle", "ppo+oracle", "football_oracle_more_updates", "ppo+oracle"),
        Row("mpr", "ppo+mpr-nors", "football_oracle_more_updates", "ppo+mpr-nors"),
    ], Fixed("fixed: stands still (idle)", "football_baselines.csv",
             {"pool": "v2", "goalkeeper": "idle", "shooters": "pi_3..pi_9"}, "reward_per_episode")),
}


def final_returns(results: Path, study: str, method: str) -> dict[int, float]:
    """Each finished seed's final test return (the last point of its curve), by seed."""
    out = {}
    for f in sorted((results / study / "runs" / method).glob("seed_*/result.json")):
        r = json.loads(f.read_text())
        out[int(r["seed"])] = float(r["final_test_return"])
    return dict(sorted(out.items()))


def interval(samples: tuple[np.ndarray, ...], statistic, seed: int) -> tuple[float, float]:
    """95% percentile bootstrap interval of statistic(*samples), each sample resampled on its own."""
    res = stats.bootstrap(samples, statistic, n_resamples=RESAMPLES, confidence_level=CONFIDENCE,
                          method="percentile", vectorized=True, paired=False,
                          rng=np.random.default_rng(seed))
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def _mean(x, axis=-1):
    return np.mean(x, axis=axis)


def _gain(plain, oracle, axis=-1):
    return np.mean(oracle, axis=axis) - np.mean(plain, axis=axis)


def _fraction(plain, oracle, mpr, axis=-1):
    return (np.mean(mpr, axis=axis) - np.mean(plain, axis=axis)) / _gain(plain, oracle, axis)


def fixed_value(results: Path, fixed: Fixed) -> float:
    with open(results / fixed.csv, newline="") as f:
        rows = [r for r in csv.DictReader(f) if all(r[k] == v for k, v in fixed.match.items())]
    if len(rows) != 1:
        raise ValueError(f"{fixed.csv}: {len(rows)} rows match {fixed.match} (expected 1)")
    return float(rows[0][fixed.column])


def table(results: Path, name: str) -> list[dict]:
    """The rows of one table, as its CSV holds them."""
    rows, fixed = TABLES[name]
    out, values = [], {}
    for k, row in enumerate(rows):
        v = final_returns(results, row.study, row.method)
        values[row.label] = np.array(list(v.values()))
        entry = {"table": name, "role": row.role, "label": row.label, "study": row.study,
                 "method": row.method, "seeds": len(v)}
        if v:
            entry.update(mean=float(np.mean(values[row.label])),
                         per_seed=" ".join(f"{x:.4f}" for x in v.values()))
        if len(v) > 1:  # one seed has no interval
            entry["ci_low"], entry["ci_high"] = interval((values[row.label],), _mean, k)
        out.append(entry)
    out.append({"table": name, "role": "fixed", "label": fixed.label, "study": fixed.csv, "method": "",
                "seeds": 0, "mean": fixed_value(results, fixed)})
    plain = values[next(r.label for r in rows if r.role == "plain")]
    oracle = values[next(r.label for r in rows if r.role == "oracle")]
    if len(plain) > 1 and len(oracle) > 1:
        low, high = interval((plain, oracle), _gain, 100)
        out.append({"table": name, "role": "gain", "label": "oracle - plain", "study": "", "method": "",
                    "seeds": min(len(plain), len(oracle)), "mean": float(_gain(plain, oracle)),
                    "ci_low": low, "ci_high": high})
        resolved = low > 0 or high < 0
        for k, row in enumerate(rows):
            if row.role not in ("mpr", "ablation") or len(values[row.label]) < 2:
                continue
            entry = {"table": name, "role": "captured", "label": f"captured by {row.label}", "study": "",
                     "method": row.method, "seeds": len(values[row.label])}
            if resolved:
                low, high = interval((plain, oracle, values[row.label]), _fraction, 200 + k)
                entry.update(mean=float(_fraction(plain, oracle, values[row.label])), ci_low=low,
                             ci_high=high)
            else:
                entry["note"] = "gain not resolved"
            out.append(entry)
    return [{key: (round(v, 4) if isinstance(v, float) else v) for key, v in e.items()} for e in out]


COLUMNS = ["table", "role", "label", "study", "method", "seeds", "mean", "ci_low", "ci_high", "per_seed",
           "note"]


def curves(results: Path, name: str, rows: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4))
    for row in TABLES[name][0]:
        runs = sorted((results / row.study / "runs" / row.method).glob("seed_*/metrics.csv"))
        if not runs:
            continue
        series = []
        for f in runs:
            with open(f, newline="") as fh:
                data = list(csv.DictReader(fh))
            series.append((np.array([int(r["step"]) for r in data]),
                           np.array([float(r["test_return_ma"]) for r in data])))
        n = min(len(s[0]) for s in series)
        mean = np.mean([s[1][:n] for s in series], axis=0)
        style = {"oracle": dict(linestyle="--", linewidth=2.2, color="black"),
                 "plain": dict(linewidth=2.2, color="gray")}.get(row.role, {})
        ax.plot(series[0][0][:n], mean, label=f"{row.label} ({len(series)})", **style)
    fixed = next(r for r in rows if r["role"] == "fixed")
    ax.axhline(fixed["mean"], linestyle=":", color="gray", label=fixed["label"])
    ax.set_xlabel("training steps")
    ax.set_ylabel("test return (moving average), mean over seeds")
    ax.set_title(f"{name}: the oracle bound")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--results", type=Path, default=Path("results"))
    parser.add_argument("--out", type=Path, default=Path("results/reproduction"))
    parser.add_argument("--tables", default=",".join(TABLES), help="comma-separated tables to write")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for name in args.tables.split(","):
        if name not in TABLES:
            parser.error(f"unknown table {name!r}; expected one of {', '.join(TABLES)}")
        rows = table(args.results, name)
        write_csv(args.out / f"{name}.csv", [{c: r.get(c, "") for c in COLUMNS} for r in rows])
        curves(args.results, name, rows, args.out / f"{name}_curves.png")
        for r in rows:
            span = f" [{r['ci_low']}, {r['ci_high']}]" if "ci_low" in r else ""
            value = r.get("mean", "" if "note" in r else "not run")
            print(f"{name:>10} {r['role']:>9} {r['label']:<45} {value}{span} {r.get('note', '')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
