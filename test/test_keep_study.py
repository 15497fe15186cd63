"""The Keep study: PPO+MPR learns against random test opponents, runs repeat exactly, the folder and the
command line behave as for Push."""
import csv
import json
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch
from thresholds import threshold

from mpr_ros.checkpoint import load_checkpoint
from mpr_ros.envs import keep
from mpr_ros.learners.ppo import PPO, PPOConfig
from mpr_ros.methods import get_method
from mpr_ros.representation import PhiConfig
from mpr_ros.study import StudyConfig, main, run_study, train_run
from mpr_ros.study_keep import rollout

TINY = dict(total_steps=6400, num_envs=16, test_every=1600, test_episodes=8, num_sample=4,
            resample_every=3200, mds_episodes=2, num_projections=10,
            ppo=PPOConfig(update_iterations=4, minibatch_size=128, encoder_updates=2, buffer_episodes=64))


def metrics(run):
    with open(run / "metrics.csv", newline="") as f:
        return [{k: v for k, v in row.items() if k != "wall_s"} for row in csv.DictReader(f)]


def evaluate(learner, episodes=300, seed=123):
    """Mean return against random test opponents; learner None is the zero-force keeper."""
    rng = np.random.default_rng(seed)
    env = keep.KeepBatch(episodes, seed=seed)
    opponents = keep.sample_test_opponents(episodes, rng)
    if learner is not None:
        return float(rollout(env, learner, opponents, np.zeros(episodes, int), rng, True).returns.mean())
    obs, total = env.reset(), np.zeros(episodes)
    for _ in range(env.config.episode_length):
        obs, r, _ = env.step(np.zeros((episodes, 2)), keep.puller_force(obs, opponents))
        total += r
    return float(total.mean())


def load(path):
    tensors, meta = load_checkpoint(path)
    learner = PPO(keep.OBS_DIM, keep.ACTION_DIM, keep.ACTION_DIM, meta["action_bound"],
                  get_method(meta["method"]), PPOConfig.from_dict(meta["ppo"]))
    learner.load_state_dict(tensors)
    return learner, meta


def learned_minus_zero(seed: int, out=None, broken: bool = False) -> float:
    """PPO+MPR-NoRS after 96,000 steps against random test opponents, minus the zero-force keeper (300
    episodes each). broken: learning rates 0, so no network ever changes."""
    ppo = PPOConfig(learning_rate=0.0, phi=PhiConfig(learning_rate=0.0)) if broken else PPOConfig()
    cfg = StudyConfig.for_env("keep", methods=("ppo+mpr-nors",), seeds=(seed,), total_steps=96_000, ppo=ppo)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(out or tmp)
        train_run(cfg, "ppo+mpr-nors", seed, out)
        learner, meta = load(out / "runs" / "ppo+mpr-nors" / f"seed_{seed}" / "checkpoint.safetensors")
    d2 = np.asarray(meta["d2"])
    assert d2.shape == (4, 4) and np.all(d2[~np.eye(4, dtype=bool)] > 0)
    assert len(meta["reference_representations"]) == 4
    return evaluate(learner) - evaluate(None)


def test_ppo_mpr_beats_a_zero_force_keeper_against_random_test_opponents(tmp_path):
    """Learning test: PPO+MPR-NoRS, about a minute on 2 cores. Doing nothing leaves the ball circling the
    puller's target (about -28 per episode); the threshold comes from 12 seeds of this run, and frozen
    learning rates fall below it (results/test_distributions/)."""
    gain = learned_minus_zero(0, tmp_path)
    assert gain >= threshold("keep_learning", "learned_minus_zero"), gain


@pytest.mark.parametrize("method", ["ppo", "ppo+mpr-rs", "ppo+actpred", "ppo+triplet"])
def test_every_method_runs_and_repeats_exactly(tmp_path, method):
    cfg = StudyConfig.for_env("keep", methods=(method,), seeds=(2,), **TINY)
    a = train_run(cfg, method, 2, tmp_path / "a")
    b = train_run(cfg, method, 2, tmp_path / "b")
    assert a["final_test_return"] == b["final_test_return"]
    run = tmp_path / "a" / "runs" / method / "seed_2"
    rows = metrics(run)
    assert rows == metrics(tmp_path / "b" / "runs" / method / "seed_2")
    assert [r["step"] for r in rows] == ["1600", "3200", "4800", "6400"]
    with np.load(run / "analysis.npz", allow_pickle=False) as analysis:
        if method == "ppo+mpr-rs":
            assert list(analysis["d2_steps"]) == [0, 3200, 6400]
        assert ("z_mds" in analysis.files) == (method != "ppo")
        if method != "ppo":
            assert analysis["z_mds"].shape == (7, 2, 32)  # 4 training + 3 unseen opponents


def test_normalized_d2_has_largest_entry_one(tmp_path):
    cfg = StudyConfig.for_env("keep", methods=("ppo+mpr-nors",), seeds=(0,), normalize_d2=True, **TINY)
    train_run(cfg, "ppo+mpr-nors", 0, tmp_path)
    _, meta = load(tmp_path / "runs" / "ppo+mpr-nors" / "seed_0" / "checkpoint.safetensors")
    d2 = np.asarray(meta["d2"])
    assert d2.max() == pytest.approx(1.0) and np.all(np.diag(d2) == 0)


def test_checkpoint_restores_the_same_policy(tmp_path):
    cfg = StudyConfig.for_env("keep", methods=("ppo+mpr-nors",), seeds=(0,), **TINY)
    train_run(cfg, "ppo+mpr-nors", 0, tmp_path)
    path = tmp_path / "runs" / "ppo+mpr-nors" / "seed_0" / "checkpoint.safetensors"
    (a, meta), (b, _) = load(path), load(path)
    obs = np.random.default_rng(0).normal(size=(16, keep.OBS_DIM)).astype(np.float32)
    za, _ = a.encode_step(obs, None)
    zb, _ = b.encode_step(obs, None)
    torch.testing.assert_close(za, zb)
    np.testing.assert_array_equal(a.act(obs, za, True)[0], b.act(obs, zb, True)[0])
    assert meta["obs_labels"] == list(keep.EGO_OBS_LABELS) and meta["env"] == "keep"


def test_keep_study_writes_its_folder_and_resumes(tmp_path):
    cfg = StudyConfig.for_env("keep", methods=("ppo", "ppo+mpr-rs"), seeds=(0,), **TINY)
    out = tmp_path / "study"
    rows = run_study(cfg, out, workers=2, quiet=True)
    assert {r["method"] for r in rows} == {"ppo", "ppo+mpr-rs"}
    for name in ("config.json", "summary.csv", "curves.png", "mds.png", "mds_distances.json", "timing.csv"):
        assert (out / name).stat().st_size > 0, name
    distances = json.loads((out / "mds_distances.json").read_text())
    assert distances["method"] == "ppo+mpr-rs" and len(distances["opponents"]) == 7
    done = out / "runs" / "ppo" / "seed_0" / "result.json"
    before = done.stat().st_mtime_ns
    held = StudyConfig.from_dict(json.loads((out / "config.json").read_text()))
    run_study(held, out, workers=1, quiet=True)
    assert done.stat().st_mtime_ns == before  # the config survives its JSON round trip: same study


def test_command_line_runs_keep(tmp_path):
    out = tmp_path / "k"
    assert main(["--env", "keep", "--out", str(out), "--methods", "ppo", "--seeds", "0", "--total-steps",
                 "3200", "--test-every", "3200", "--train-opponents", "(45,1,0.5),(0,1,0.3)",
                 "--test-opponent", "(90,1,0.4)", "--quiet"]) == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["env"] == "keep" and cfg["train_opponents"] == [[45, 1, 0.5], [0, 1, 0.3]]
    assert cfg["test_opponent"] == [90, 1, 0.4] and cfg["num_envs"] == 64


@pytest.mark.parametrize("args, message", [
    (["--methods", "dqn"], "method 'dqn' does not run on keep"),
    (["--train-opponents", "(45,1),(0,1,0.3)"], "malformed opponent spec"),
    (["--train-opponents", "(45,1,0.5),(0,1,9)"], "force must be in"),
    (["--test-opponent", "(400,1,0.5)"], "angle must be degrees"),
    (["--test-opponent", "(0,1,0.5),(1,1,0.5)"], "'random' or one triple"),
])
def test_bad_keep_command_lines_are_named(tmp_path, capsys, args, message):
    with pytest.raises(SystemExit) as e:
        main(["--env", "keep", "--out", str(tmp_path / "x"), *args])
    assert e.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
