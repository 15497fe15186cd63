"""The study: MPR learns, runs repeat exactly, the results folder is never overwritten, bad input is named."""
import csv
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import needs_tensorboard
from thresholds import threshold

from mpr_ros.checkpoint import load_checkpoint
from mpr_ros.envs import push
from mpr_ros.learners.dqn import DQN, DQNConfig
from mpr_ros.methods import get_method
from mpr_ros.representation import PhiConfig
from mpr_ros.studies.config import StudyConfig
from mpr_ros.studies.push import rollout, train_run
from mpr_ros.studies.run import run_study
from mpr_ros.study import main

TINY = dict(total_steps=1200, test_every=400, test_episodes=4, num_sample=20, resample_every=600,
            mds_episodes=3, dqn=DQNConfig(learning_starts=400, buffer_episodes=200))


def metrics(run):
    """metrics.csv rows without the wall-clock column, which no two runs share."""
    with open(run / "metrics.csv", newline="") as f:
        return [{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader(f)]


def evaluate(learner, d, episodes=200, seed=123):
    env = push.PushBatch(episodes, seed=seed)
    rng = np.random.default_rng(seed)
    played = rollout(env, learner, np.full(episodes, d), np.zeros(episodes, int), 0.0, rng)
    return float(played.returns.mean())


LEARNING_STEPS = 20_000
"""The learning test's budget: at 12,000 steps the gain over a random attacker spread from 3.2 to 12.3 over
12 seeds, too widely for a threshold above 0 (results/test_distributions/push_learning_12k.csv)."""


def learned_minus_random(seed: int, out=None, broken: bool = False,
                         total_steps: int = LEARNING_STEPS) -> float:
    """DQN+MPR-NoRS after ``total_steps`` steps against d = 0.5, minus a uniformly random attacker (200
    episodes each). broken: learning rates 0, so neither the Q-network nor phi ever changes."""
    dqn = DQNConfig(learning_rate=0.0, phi=PhiConfig(learning_rate=0.0)) if broken else DQNConfig()
    cfg = StudyConfig(methods=("dqn+mpr-nors",), seeds=(seed,), total_steps=total_steps, dqn=dqn)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(out or tmp)
        train_run(cfg, "dqn+mpr-nors", seed, out)
        run = out / "runs" / "dqn+mpr-nors" / f"seed_{seed}"
        tensors, meta = load_checkpoint(run / "checkpoint.safetensors")
    learner = DQN(push.OBS_DIM, push.NUM_ACTIONS, push.NUM_ACTIONS, get_method(meta["method"]),
                  DQNConfig.from_dict(meta["dqn"]))
    learner.load_state_dict(tensors)
    assert len(meta["reference_representations"]) == 4 and len(meta["d2"]) == 4
    return evaluate(learner, push.TEST_THRESHOLD) - evaluate(None, push.TEST_THRESHOLD)


def test_mpr_nors_beats_a_random_ego_against_the_unseen_opponent(tmp_path):
    """Learning test: DQN+MPR-NoRS, a couple of minutes on 2 cores. Against a guarding d = 0.5 defender a
    uniformly random attacker scores about -22.6 per episode (bench/push_baselines.py); the threshold comes
    from 12 seeds of this run, and frozen learning rates fall below it (results/test_distributions/)."""
    gain = learned_minus_random(0, tmp_path)
    assert gain >= threshold("push_learning", "learned_minus_random"), gain


@pytest.mark.parametrize("method", ["dqn", "dqn+mpr-rs", "dpiqn", "dqn+triplet"])
def test_every_method_runs_and_repeats_exactly(tmp_path, method):
    cfg = StudyConfig(methods=(method,), seeds=(3,), **TINY)
    a = train_run(cfg, method, 3, tmp_path / "a")
    b = train_run(cfg, method, 3, tmp_path / "b")
    assert a["final_test_return"] == b["final_test_return"]
    run = tmp_path / "a" / "runs" / method / "seed_3"
    rows_a, rows_b = metrics(run), metrics(tmp_path / "b" / "runs" / method / "seed_3")
    assert rows_a == rows_b
    assert [r["step"] for r in rows_a] == ["400", "800", "1200"]  # one row per test
    with np.load(run / "analysis.npz", allow_pickle=False) as analysis:
        assert analysis["initial_tables"].shape == (4, 5, 5)
        assert analysis["initial_tables"].sum() == 4 * 20 * 25
        if method == "dqn+mpr-rs":
            assert list(analysis["d2_steps"]) == [0, 600, 1200]
        assert ("z_train" in analysis.files) == (method != "dqn")


def test_a_run_reports_every_step_to_the_progress_bar_in_few_reports(tmp_path, monkeypatch):
    """All its steps reach the study's progress bar, at most one report per PROGRESS_EVERY_S and the last
    (on Ray each report is an actor call), and how often it reports changes nothing the run computes."""
    import mpr_ros.studies.run as study_run

    class Progress:
        def __init__(self):
            self.reports = []

        def put(self, n):
            self.reports.append(n)

    cfg = StudyConfig(methods=("dqn",), seeds=(0,), **TINY)
    every = Progress()
    monkeypatch.setattr(study_run, "PROGRESS_EVERY_S", 0.0)
    train_run(cfg, "dqn", 0, tmp_path / "every", every)
    assert sum(every.reports) == cfg.total_steps and len(every.reports) > 2  # one an iteration
    batched = Progress()
    monkeypatch.setattr(study_run, "PROGRESS_EVERY_S", 3600.0)
    train_run(cfg, "dqn", 0, tmp_path / "batched", batched)
    assert batched.reports == [cfg.total_steps]
    assert metrics(tmp_path / "every" / "runs" / "dqn" / "seed_0") == \
        metrics(tmp_path / "batched" / "runs" / "dqn" / "seed_0")


def test_normalized_d2_has_largest_entry_one(tmp_path):
    cfg = StudyConfig(methods=("dqn+mpr-nors",), seeds=(0,), normalize_d2=True, **TINY)
    train_run(cfg, "dqn+mpr-nors", 0, tmp_path)
    _, meta = load_checkpoint(tmp_path / "runs" / "dqn+mpr-nors" / "seed_0" / "checkpoint.safetensors")
    d2 = np.asarray(meta["d2"])
    assert d2.max() == pytest.approx(1.0) and np.all(np.diag(d2) == 0)


def test_checkpoint_restores_the_same_greedy_policy(tmp_path):
    cfg = StudyConfig(methods=("dqn+mpr-nors",), seeds=(0,), **TINY)
    train_run(cfg, "dqn+mpr-nors", 0, tmp_path)
    tensors, meta = load_checkpoint(tmp_path / "runs" / "dqn+mpr-nors" / "seed_0" / "checkpoint.safetensors")
    a = DQN(6, 5, 5, get_method("dqn+mpr-nors"), DQNConfig.from_dict(meta["dqn"]))
    b = DQN(6, 5, 5, get_method("dqn+mpr-nors"), DQNConfig.from_dict(meta["dqn"]))
    a.load_state_dict(tensors)
    b.load_state_dict(tensors)
    obs = np.random.default_rng(0).normal(size=(16, 6)).astype(np.float32)
    za, _ = a.encode_step(obs, None)
    zb, _ = b.encode_step(obs, None)
    torch.testing.assert_close(a.q(torch.as_tensor(obs), za), b.q(torch.as_tensor(obs), zb))
    assert meta["obs_labels"] == list(push.EGO_OBS_LABELS)


def test_study_writes_its_folder_resumes_and_refuses_another_study(tmp_path):
    cfg = StudyConfig(methods=("dqn", "dqn+mpr-nors"), seeds=(0,), **TINY)
    out = tmp_path / "study"
    rows = run_study(cfg, out, train_run, workers=2, quiet=True)
    assert {r["method"] for r in rows} == {"dqn", "dqn+mpr-nors"}
    for name in ("config.json", "summary.csv", "curves.png", "heatmaps.png", "mds.png", "mds_distances.json",
                 "timing.csv"):
        assert (out / name).stat().st_size > 0, name
    done = out / "runs" / "dqn" / "seed_0" / "result.json"
    before = done.stat().st_mtime_ns
    run_study(cfg, out, train_run, workers=1, quiet=True)  # same study: nothing to redo
    assert done.stat().st_mtime_ns == before
    assert len((out / "timing.csv").read_text().splitlines()) == 2  # header + the one invocation that ran
    config_before = (out / "config.json").read_text()
    other = StudyConfig(methods=("dqn",), seeds=(0,), **{**TINY, "total_steps": 1600})
    with pytest.raises(ValueError, match="holds another study.*total_steps"):
        run_study(other, out, train_run, workers=1, quiet=True)
    assert (out / "config.json").read_text() == config_before
    assert json.loads(config_before)["total_steps"] == 1200


@pytest.mark.parametrize("args, message", [
    (["--methods", "dqn,ppo-magic"], "unknown method 'ppo-magic'"),
    (["--env", "pong"], "unknown env 'pong'"),
    (["--test-opponent", "-0.5"], "threshold d must be finite and >= 0"),
    (["--train-opponents", "0.1,abc"], "comma-separated list of defender thresholds"),
    (["--total-steps", "0"], "total_steps"),
    (["--num-envs", "0"], "num_envs must be >= 1"),
    (["--seeds", "-1"], "non-negative"),
])
def test_bad_command_lines_are_named(tmp_path, capsys, args, message):
    with pytest.raises(SystemExit) as e:
        main(["--out", str(tmp_path / "x"), *args])
    assert e.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_a_folder_that_is_not_a_study_is_refused(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    result = subprocess.run([sys.executable, "-m", "mpr_ros.study", "--out", str(tmp_path),
                             "--methods", "dqn", "--seeds", "0", "--total-steps", "1000"],
                            capture_output=True, text=True)
    assert result.returncode == 2
    assert "not empty and holds no study config.json" in result.stderr
    assert [p.name for p in tmp_path.iterdir()] == ["notes.txt"]


@needs_tensorboard
def test_tensorboard_draws_the_metrics_rows_and_changes_no_result(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    args = ["--methods", "dqn", "--seeds", "0", "--total-steps", "1200", "--test-every", "400",
            "--test-episodes", "4", "--num-sample", "20", "--mds-episodes", "3",
            "--dqn.learning-starts", "400", "--dqn.buffer-episodes", "200", "--workers", "1", "--quiet"]
    assert main(["--out", str(tmp_path / "plain"), *args]) == 0
    assert main(["--out", str(tmp_path / "drawn"), "--tensorboard", str(tmp_path / "tb"), *args]) == 0
    run = tmp_path / "drawn" / "runs" / "dqn" / "seed_0"
    assert metrics(run) == metrics(tmp_path / "plain" / "runs" / "dqn" / "seed_0")
    assert json.loads((tmp_path / "drawn" / "config.json").read_text()) == \
        json.loads((tmp_path / "plain" / "config.json").read_text())
    with open(run / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    board = EventAccumulator(str(tmp_path / "tb" / "dqn" / "seed_0"))
    board.Reload()
    columns = [c for c in rows[0] if c != "step"]
    assert sorted(board.Tags()["scalars"]) == sorted(columns)
    for column in columns:
        drawn = [(e.step, e.value) for e in board.Scalars(column)]
        written = [(int(r["step"]), float(r[column])) for r in rows if r[column] != ""]
        assert [s for s, _ in drawn] == [s for s, _ in written], column
        np.testing.assert_allclose([v for _, v in drawn], [v for _, v in written], rtol=1e-6, err_msg=column)
