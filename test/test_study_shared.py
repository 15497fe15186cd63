"""One study folder, many invocations, and runs on Ray: the same files as the local pool's, no run trained
twice, and no half-written run folder after a worker is killed."""
import csv
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import REPO, needs_ray

from mpr_ros.checkpoint import load_checkpoint
from mpr_ros.learners.dqn import DQNConfig
from mpr_ros.studies import run
from mpr_ros.studies.config import StudyConfig
from mpr_ros.studies.folders import claim_run, prepare_folder, read_config, run_dir, run_done
from mpr_ros.studies.push import train_run
from mpr_ros.studies.run import run_study

TINY = dict(total_steps=1200, test_every=400, test_episodes=4, num_sample=20, resample_every=600,
            mds_episodes=3, dqn=DQNConfig(learning_starts=400, buffer_episodes=200))
SHORT = StudyConfig(methods=("dqn", "dqn+mpr-nors"), seeds=(0, 1), total_steps=2000)
"""The short Push study that the local pool and Ray must write alike."""
TEST_DIR = Path(__file__).resolve().parent


# --- what the workers run: module level, so that spawned workers and Ray's import them ------------------

def killed_once(cfg, method, seed, out, progress):
    """train_run, whose worker dies the first time just before it writes result.json (the run's other files
    are written by then); a marker file beside the study folder says whether it has died."""
    marker = Path(out).parent / f"killed-{method}-{seed}"
    if not marker.exists():
        marker.touch()
        write_json = run.write_json

        def die_before_result(path, value):
            if Path(path).name == "result.json":
                os._exit(1)
            write_json(path, value)
        run.write_json = die_before_result
    return train_run(cfg, method, seed, out, progress)


def counted(cfg, method, seed, out, progress):
    """train_run, logged to trained.log beside the study folder, and slow to start, so that an invocation
    running at the same time reaches a run while this one holds it."""
    with open(Path(out).parent / "trained.log", "a") as f:
        f.write(f"{method} {seed}\n")
    time.sleep(3)
    return train_run(cfg, method, seed, out, progress)


# --- helpers --------------------------------------------------------------------------------------------

def run_files(folder: Path) -> dict:
    """A run's files as the study wrote them, less the wall-clock figures no two runs share (result.json's
    wall_s, metrics.csv's wall_s column); the analysis arrays byte for byte, the checkpoint's tensors byte
    for byte and its metadata (safetensors orders its header's keys differently from one save to the
    next)."""
    result = json.loads((folder / "result.json").read_text())
    result.pop("wall_s")
    with open(folder / "metrics.csv", newline="") as f:
        rows = [{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader(f)]
    tensors, metadata = load_checkpoint(folder / "checkpoint.safetensors")
    return {"result": result, "metrics": rows, "analysis": (folder / "analysis.npz").read_bytes(),
            "tensors": {k: (v.dtype, v.shape, v.numpy().tobytes()) for k, v in tensors.items()},
            "metadata": metadata}


def leftovers(out: Path) -> list[str]:
    """Lock files and unfinished run folders: none may stay once the invocations are done."""
    return sorted(str(p.relative_to(out)) for p in out.rglob(".*"))


def trained(log: Path) -> list[str]:
    return sorted(log.read_text().splitlines()) if log.exists() else []


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """SHORT on the local pool."""
    out = tmp_path_factory.mktemp("reference") / "study"
    run_study(SHORT, out, train_run, workers=2, quiet=True)
    return out


@pytest.fixture(scope="module")
def cluster():
    """A Ray cluster of 2 CPUs on this machine, whose workers import this module (the train functions
    above), for the module's tests."""
    import ray

    path = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (str(TEST_DIR), path) if p)
    try:
        ray.init(num_cpus=2, include_dashboard=False)
    finally:
        if path is None:
            del os.environ["PYTHONPATH"]
        else:
            os.environ["PYTHONPATH"] = path
    yield ray
    ray.shutdown()


# --- one folder, many invocations -----------------------------------------------------------------------

def test_invocations_with_other_seeds_and_methods_merge_into_one_folder(tmp_path):
    out = tmp_path / "study"
    run_study(StudyConfig(methods=("dqn",), seeds=(0,), **TINY), out, train_run, workers=1, quiet=True)
    rows = run_study(StudyConfig(methods=("dqn", "dqn+mpr-nors"), seeds=(1,), **TINY), out, train_run,
                     workers=2, quiet=True)
    held = json.loads((out / "config.json").read_text())
    assert held["methods"] == ["dqn", "dqn+mpr-nors"] and held["seeds"] == [0, 1]
    assert {(m, s) for m in held["methods"] for s in held["seeds"] if run_done(out, m, s)} == {
        ("dqn", 0), ("dqn", 1), ("dqn+mpr-nors", 1)}
    assert {r["method"]: r["seeds"] for r in rows} == {"dqn": 2, "dqn+mpr-nors": 1}  # the folder's summary
    assert leftovers(out) == []
    # a subset of what the folder holds: nothing to run, nothing rewritten
    config = (out / "config.json").read_text()
    run_study(StudyConfig(methods=("dqn",), seeds=(1,), **TINY), out, train_run, workers=1, quiet=True)
    assert (out / "config.json").read_text() == config


def test_a_setting_other_than_methods_and_seeds_is_refused_by_name(tmp_path):
    out = tmp_path / "study"
    prepare_folder(out, StudyConfig(methods=("dqn",), seeds=(0,), **TINY))
    config = (out / "config.json").read_text()
    with pytest.raises(ValueError, match=r"holds another study \(differs in: num_sample, test_every\)"):
        prepare_folder(out, StudyConfig(methods=("dqn",), seeds=(1,), **{**TINY, "num_sample": 21,
                                                                         "test_every": 600}))
    assert (out / "config.json").read_text() == config
    assert leftovers(out) == []


def test_a_run_claimed_by_another_invocation_is_left_to_it(tmp_path):
    out = tmp_path / "study"
    log = tmp_path / "trained.log"
    cfg = StudyConfig(methods=("dqn",), seeds=(0, 1), **TINY)
    prepare_folder(out, cfg)
    with claim_run(out, "dqn", 1) as claimed:  # another invocation is training seed 1
        assert claimed
        run_study(cfg, out, counted, workers=2, quiet=True)
        assert run_done(out, "dqn", 0) and not run_dir(out, "dqn", 1).exists()
    assert trained(log) == ["dqn 0"]
    run_study(cfg, out, counted, workers=2, quiet=True)  # that invocation died: its run is free again
    assert trained(log) == ["dqn 0", "dqn 1"] and run_done(out, "dqn", 1)
    assert leftovers(out) == []


LOCAL_INVOCATION = """
import sys
from pathlib import Path
sys.path.insert(0, {test_dir!r})
from test_study_shared import TINY, counted
from mpr_ros.studies.config import StudyConfig
from mpr_ros.studies.run import run_study
cfg = StudyConfig(methods=("dqn",), seeds=(0, 1, 2), **TINY)
run_study(cfg, Path({out!r}), counted, workers=2, quiet=True)
"""


def test_a_folder_whose_runs_came_without_their_arrays_is_still_summarized(tmp_path, reference):
    """Weights and analysis arrays are not committed: a study folder cloned from another machine, or filled
    in on several, has runs without analysis.npz; its summary and pictures come from the runs that have
    them."""
    out = tmp_path / "study"
    shutil.copytree(reference, out)
    for p in [*out.glob("*.png"), out / "mds_distances.json", out / "summary.csv"]:
        p.unlink()
    (run_dir(out, "dqn+mpr-nors", 0) / "analysis.npz").unlink()
    run.summarize(out, read_config(out))
    assert (out / "summary.csv").read_text() == (reference / "summary.csv").read_text()
    assert (out / "mds.png").exists() and (out / "curves.png").exists()
    assert json.loads((out / "mds_distances.json").read_text()).keys() == \
        json.loads((reference / "mds_distances.json").read_text()).keys()


@pytest.mark.parametrize("pool", ["local", pytest.param("ray", marks=needs_ray)])
def test_two_invocations_at_once_train_each_run_once(tmp_path, pool, request):
    """A local-pool invocation (another process) and one here, on the local pool or on Ray, at the same
    time on one folder with overlapping seeds."""
    if pool == "ray":
        request.getfixturevalue("cluster")
    out = tmp_path / "study"
    script = LOCAL_INVOCATION.format(test_dir=str(TEST_DIR), out=str(out))
    other = subprocess.Popen([sys.executable, "-c", script], cwd=REPO)
    try:
        run_study(StudyConfig(methods=("dqn",), seeds=(1, 2, 3), **TINY), out, counted, workers=2,
                  quiet=True, ray="auto" if pool == "ray" else None)
    finally:
        assert other.wait(timeout=600) == 0
    assert trained(tmp_path / "trained.log") == ["dqn 0", "dqn 1", "dqn 2", "dqn 3"]
    assert json.loads((out / "config.json").read_text())["seeds"] in ([0, 1, 2, 3], [1, 2, 3, 0])
    assert all(run_done(out, "dqn", s) for s in range(4))
    assert leftovers(out) == []


# --- a killed worker -------------------------------------------------------------------------------------

def test_a_killed_local_worker_leaves_no_run_folder_and_the_run_resumes(tmp_path, reference):
    out = tmp_path / "study"
    cfg = StudyConfig(methods=("dqn+mpr-nors",), seeds=(0,), total_steps=SHORT.total_steps)
    with pytest.raises(RuntimeError, match="1 run"):
        run_study(cfg, out, killed_once, workers=1, quiet=True)
    # its files were written, but only into the hidden sibling: nothing looks finished
    assert not run_dir(out, "dqn+mpr-nors", 0).exists()
    assert (out / "runs" / "dqn+mpr-nors" / ".seed_0.partial" / "checkpoint.safetensors").exists()
    run_study(cfg, out, killed_once, workers=1, quiet=True)
    assert run_files(run_dir(out, "dqn+mpr-nors", 0)) == run_files(run_dir(reference, "dqn+mpr-nors", 0))
    assert leftovers(out) == []


# --- on Ray -----------------------------------------------------------------------------------------------

@needs_ray
def test_ray_writes_the_local_pools_files(tmp_path, reference, cluster):
    out = tmp_path / "study"
    run_study(SHORT, out, train_run, quiet=True, ray="auto")
    for m in SHORT.methods:
        for s in SHORT.seeds:
            assert run_files(run_dir(out, m, s)) == run_files(run_dir(reference, m, s)), (m, s)
    assert (out / "summary.csv").read_text() == (reference / "summary.csv").read_text()
    assert (out / "config.json").read_text() == (reference / "config.json").read_text()
    assert leftovers(out) == []


@needs_ray
def test_ray_retries_a_killed_worker_and_the_run_comes_out_whole(tmp_path, reference, cluster):
    out = tmp_path / "study"
    cfg = StudyConfig(methods=("dqn+mpr-nors",), seeds=(0,), total_steps=SHORT.total_steps)
    run_study(cfg, out, killed_once, quiet=True, ray="auto")
    assert (tmp_path / "killed-dqn+mpr-nors-0").exists()  # it did die once
    assert run_files(run_dir(out, "dqn+mpr-nors", 0)) == run_files(run_dir(reference, "dqn+mpr-nors", 0))
    assert leftovers(out) == []


@needs_ray
def test_the_command_line_adds_seeds_on_ray(tmp_path, reference, cluster):
    """`study --ray auto` from another process, on the cluster this module started: the folder takes a
    seed more, trained on Ray, as the local pool trained it."""
    out = tmp_path / "study"
    run_study(StudyConfig(methods=("dqn",), seeds=(0,), total_steps=SHORT.total_steps), out, train_run,
              workers=1, quiet=True)
    subprocess.run([sys.executable, "-m", "mpr_ros.study", "--methods", "dqn", "--seeds", "1",
                    "--total-steps", str(SHORT.total_steps), "--ray", "auto", "--quiet", "--out", str(out)],
                   cwd=REPO, check=True, timeout=600)
    assert json.loads((out / "config.json").read_text())["seeds"] == [0, 1]
    for s in (0, 1):
        assert run_files(run_dir(out, "dqn", s)) == run_files(run_dir(reference, "dqn", s))
    assert leftovers(out) == []


def test_rays_step_counter_loads_without_torch():
    """Ray's actor process imports the module of the actor's class: the step counter's must not pull in
    torch and the learners beside the runs."""
    loaded = subprocess.run([sys.executable, "-c", "import sys, mpr_ros.studies.step_counter; "
                             "print(sorted(m for m in ('torch', 'numpy', 'mpr_ros.studies.run') "
                             "if m in sys.modules))"], cwd=REPO, check=True, capture_output=True, text=True)
    assert loaded.stdout.strip() == "[]"
