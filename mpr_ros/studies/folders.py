"""The results folder of a study: its layout, and files written so that a stopped study leaves no half file.

    config.json                          the study config: every method and seed asked of the folder so far
    timing.csv                           one row per invocation that ran runs (a resumed study has several)
    runs/<method>/seed_<k>/metrics.csv   one row per test
    runs/<method>/seed_<k>/checkpoint.safetensors, analysis.npz, result.json
    summary.csv, curves.png, mds.png, mds_distances.json, heatmaps.png (Push)

A folder holding a different study is refused, never overwritten; a folder holding the same study, whatever
methods and seeds were asked of it before, takes this invocation's too and resumes. A run is written into
a hidden sibling of its folder and renamed into place when it finishes, so a run folder that exists is
complete whatever killed its worker. Invocations share a folder (on one machine, or on shared storage from
a cluster's nodes) through locks: the study's while its config or summary is written, a run's while a
worker trains it, so no two invocations train the same run.
"""
from __future__ import annotations

import csv
import dataclasses
import fcntl
import json
import os
import shutil
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from mpr_ros.checkpoint import atomic_write
from mpr_ros.studies.config import StudyConfig


def run_dir(out: Path, method: str, seed: int) -> Path:
    return Path(out) / "runs" / method / f"seed_{seed}"


def run_done(out: Path, method: str, seed: int) -> bool:
    return (run_dir(out, method, seed) / "result.json").exists()


@contextmanager
def _lock(path: Path, wait: bool = True):
    """Hold an exclusive lock on the file ``path`` (True), or, when ``wait`` is False and another process
    holds it, do not (False). The file goes when the lock is released, so no lock file stays in a results
    folder; whoever opened it before then finds another file at ``path`` once it has the lock, and starts
    over on that one, so two holders never overlap."""
    path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX if wait else fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            yield False
            return
        try:
            held, there = os.fstat(fd), os.stat(path)
            if (held.st_dev, held.st_ino) == (there.st_dev, there.st_ino):
                break
        except FileNotFoundError:
            pass
        os.close(fd)
    try:
        yield True
    finally:
        os.unlink(path)
        os.close(fd)


STUDY_LOCK = ".study.lock"


def study_lock(out: Path):
    """The study's lock, held while its config.json or its summary is read and written."""
    return _lock(Path(out) / STUDY_LOCK)


def claim_run(out: Path, method: str, seed: int):
    """A run's claim: True while this process holds it, False when another process does (it is training
    the run). Released by the kernel when its holder dies, so a killed worker's run can be claimed again."""
    folder = run_dir(out, method, seed)
    return _lock(folder.with_name(f".{folder.name}.lock"), wait=False)


@contextmanager
def writing_run(out: Path, method: str, seed: int):
    """The folder a run writes its files into: a hidden sibling of its run folder, renamed into place when
    the body finishes and removed when it raises. The caller holds the run's claim (a worker of run_study
    does), so any such sibling left behind is a killed worker's and is removed first."""
    folder = run_dir(out, method, seed)
    work = folder.with_name(f".{folder.name}.partial")
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    try:
        yield work
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise
    shutil.rmtree(folder, ignore_errors=True)  # a run trained again over its folder
    os.rename(work, folder)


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


def read_config(out: Path) -> StudyConfig:
    """The study config a results folder holds."""
    config_file = Path(out) / "config.json"
    try:
        held = json.loads(config_file.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{config_file} is not valid JSON ({e}); refusing to write into {out}") from e
    try:
        # through the dataclass, so settings added since the folder was written take their defaults
        return StudyConfig.from_dict(held)
    except TypeError as e:
        raise ValueError(f"{config_file} is not a study config ({e}); refusing to write into {out}") from e


def prepare_folder(out: Path, cfg: StudyConfig) -> None:
    """Create the results folder, or check that it holds this same study (then runs resume) and add cfg's
    methods and seeds to its config."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with study_lock(out):
        config_file = out / "config.json"
        if config_file.exists():
            held = read_config(out)
            # the study, without the subset of it each invocation asks for
            mine, wanted = (dataclasses.replace(c, methods=(), seeds=()).to_dict() for c in (held, cfg))
            if mine != wanted:
                diff = sorted(k for k in set(mine) | set(wanted) if mine.get(k) != wanted.get(k))
                raise ValueError(f"results folder {out} holds another study (differs in: {', '.join(diff)}); "
                                 f"choose another --out or remove it")
            merged = dataclasses.replace(held, methods=tuple(dict.fromkeys(held.methods + cfg.methods)),
                                         seeds=tuple(dict.fromkeys(held.seeds + cfg.seeds)))
            if merged != held:
                write_json(config_file, merged.to_dict())
            return
        if any(p.name != STUDY_LOCK for p in out.iterdir()):
            raise ValueError(f"results folder {out} is not empty and holds no study config.json; "
                             f"choose another --out")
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
