"""Compare the runs of two study folders file by file: do two versions of the code give the same study?

    python tools/study_compare.py BEFORE AFTER [--out report.csv]

For every run (runs/<method>/seed_<k>/) of BEFORE: result.json and the checkpoint's metadata compared as JSON
without their timings (wall_s) and without the pool's folder (a path of the tree that ran it), metrics.csv
without its wall_s column, analysis.npz array by array, the checkpoint's tensors exactly. One row per file:
identical, or the first field that differs. Exit status 1 when any file differs or is missing.
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np
from safetensors import safe_open
from safetensors.numpy import load_file

from mpr_ros.studies.folders import write_csv

UNCOMPARED = {"wall_s", "pool"}


def strip(x):
    if isinstance(x, dict):
        return {k: strip(v) for k, v in x.items() if k not in UNCOMPARED}
    if isinstance(x, list):
        return [strip(v) for v in x]
    return x


def first_difference(a, b, where: str = "") -> str | None:
    """The path of the first differing field of two JSON values, or None."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                return f"{where}.{k} (only in one)"
            found = first_difference(a[k], b[k], f"{where}.{k}")
            if found:
                return found
        return None
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return f"{where} (length {len(a)} vs {len(b)})"
        for i, (x, y) in enumerate(zip(a, b)):
            found = first_difference(x, y, f"{where}[{i}]")
            if found:
                return found
        return None
    return None if a == b else f"{where or 'value'}: {a!r} vs {b!r}"


def metadata(path: Path) -> dict:
    with safe_open(str(path), "np") as f:
        raw = f.metadata() or {}
    return {k: json.loads(v) if v[:1] in "[{" else v for k, v in raw.items()}


def metrics_rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return [{k: v for k, v in row.items() if k not in UNCOMPARED} for row in csv.DictReader(f)]


def compare(a: Path, b: Path) -> str | None:
    """None when the two files give the same study, else what differs first."""
    if not b.exists():
        return "missing"
    if a.suffix == ".json":
        return first_difference(strip(json.loads(a.read_text())), strip(json.loads(b.read_text())))
    if a.suffix == ".csv":
        ra, rb = metrics_rows(a), metrics_rows(b)
        for i, (x, y) in enumerate(zip(ra, rb)):
            found = first_difference(x, y, f"row {i}")
            if found:
                return found
        return None if len(ra) == len(rb) else f"{len(ra)} vs {len(rb)} rows"
    if a.suffix == ".npz":
        za, zb = np.load(a), np.load(b)
        if set(za) != set(zb):
            return f"arrays {sorted(za)} vs {sorted(zb)}"
        return next((f"array {k}" for k in sorted(za) if not np.array_equal(za[k], zb[k])), None)
    if a.suffix == ".safetensors":
        ta, tb = load_file(str(a)), load_file(str(b))
        if ta.keys() != tb.keys():
            return "tensor names differ"
        differing = next((k for k in sorted(ta) if not np.array_equal(ta[k], tb[k])), None)
        if differing:
            return f"tensor {differing}"
        return first_difference(strip(metadata(a)), strip(metadata(b)), "metadata")
    return None if a.read_bytes() == b.read_bytes() else "bytes differ"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before", type=Path)
    parser.add_argument("after", type=Path)
    parser.add_argument("--out", type=Path, help="CSV of one row per compared file")
    args = parser.parse_args(argv)
    names = ("result.json", "metrics.csv", "analysis.npz", "checkpoint.safetensors")
    runs = sorted(p for p in (args.before / "runs").glob("*/seed_*") if p.is_dir())
    if not runs:
        parser.error(f"{args.before} holds no runs/<method>/seed_<k>/")
    rows = []
    for run in runs:
        rel = run.relative_to(args.before)
        for name in names:
            if (run / name).exists():
                diff = compare(run / name, args.after / rel / name)
                final = ""
                if name == "result.json" and diff != "missing":
                    final = " / ".join(f"{json.loads((d / rel / name).read_text())['final_test_return']:.4f}"
                                       for d in (args.before, args.after))
                rows.append({"file": f"{rel}/{name}", "same": diff is None, "first_difference": diff or "",
                             "final_test_return": final})
    for r in rows:
        verdict = "same" if r["same"] else "DIFFERENT"
        print(f"{verdict:9} {r['file']} {r['final_test_return']} {r['first_difference']}")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        write_csv(args.out, rows)
    return 0 if all(r["same"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
