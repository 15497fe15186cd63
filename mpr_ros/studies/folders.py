"""The results folder of a study: its layout, and files written so that a stopped study leaves no half file.

    config.json                          the study config
    timing.csv                           one row per invocation that ran runs (a resumed study has several)
    runs/<method>/seed_<k>/metrics.csv   one row per test
    runs/<method>/seed_<k>/checkpoint.safetensors, analysis.npz, result.json (written last: done)
    summary.csv, curves.png, mds.png, mds_distances.json, heatmaps.png (Push)

A folder holding a different study is refused, never overwritten; a folder holding the same study resumes.
"""
from __future__ import annotations

import csv
import json
import time
from pathlib import Path

import numpy as np

from mpr_ros.checkpoint import atomic_write
from mpr_ros.studies.config import StudyConfig


def run_dir(out: Path, method: str, seed: int) -> Path:
    return Path(out) / "runs" / method / f"seed_{seed}"


def save_npz(path, arrays: dict) -> None:
    # through a file object: np.savez would append ".npz" to a temporary file's name
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def write_json(path: Path, value) -> None:
    atomic_write(path, lambda tmp: Path(tmp).write_text(json.dumps(value, indent=2)))


def write_csv(path: Path, rows: list[dict]) -> None:
    fields = list(dict.fromkeys(k for r in rows for k in r))

    def write(tmp):
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=fields)
            w.writeheader()
            w.writerows(rows)
    atomic_write(path, write)


def prepare_folder(out: Path, cfg: StudyConfig) -> None:
    """Create the results folder, or check that it holds this same study (then runs resume)."""
    config_file = out / "config.json"
    if config_file.exists():
        try:
            held = json.loads(config_file.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{config_file} is not valid JSON ({e}); refusing to write into {out}") from e
        try:
            # through the dataclass, so settings added since the folder was written take their defaults
            held = StudyConfig.from_dict(held).to_dict()
        except TypeError as e:
            raise ValueError(f"{config_file} is not a study config ({e}); "
                             f"refusing to write into {out}") from e
        wanted = cfg.to_dict()
        if held != wanted:
            diff = sorted(k for k in set(held) | set(wanted) if held.get(k) != wanted.get(k))
            raise ValueError(f"results folder {out} holds another study (differs in: {', '.join(diff)}); "
                             f"choose another --out or remove it")
    elif out.exists() and any(out.iterdir()):
        raise ValueError(f"results folder {out} is not empty and holds no study config.json; "
                         f"choose another --out")
    else:
        out.mkdir(parents=True, exist_ok=True)
        write_json(config_file, cfg.to_dict())


def log_invocation(out: Path, started: float, runs: int, workers: int) -> None:
    """Append this invocation's wall time to timing.csv."""
    path = out / "timing.csv"
    new = not path.exists()
    with open(path, "a", newline="") as f:
        w = csv.writer(f)
        if new:
            w.writerow(["started_utc", "wall_s", "runs_finished", "workers"])
        w.writerow([time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(started)),
                    round(time.time() - started, 1), runs, workers])
