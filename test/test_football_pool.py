"""The shooter pool (mpr_ros.envs.football_shooters, mpr_ros.studies.football_pool), the Football study
(study --env football) and discrete PPO."""
import json

import numpy as np
import pytest
import torch
from conftest import needs_gfootball
from football_helpers import damaged_pool, make_pool
from thresholds import threshold

from mpr_ros.envs import football_shooters
from mpr_ros.studies import football_pool
from mpr_ros.checkpoint import CheckpointError
from mpr_ros.learners.ppo import PPO, Collection, PPOConfig
from mpr_ros.methods import get_method
from mpr_ros.policy import load_learner
from mpr_ros.studies.config import StudyConfig
from mpr_ros.studies.football import train_run
from mpr_ros.studies.run import run_study
from mpr_ros.study import main

pytestmark = pytest.mark.football


@pytest.fixture(scope="module")
def pool(tmp_path_factory):
    return make_pool(tmp_path_factory.mktemp("pool"), range(football_shooters.POOL_SIZE))


def categorical_accuracy(seed: int, broken: bool = False) -> float:
    """The categorical policy learns to pick the action its one-hot observation names (chance: 1/4): its
    greedy accuracy after 40 updates. broken: learning rate 0."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    cfg = PPOConfig(update_iterations=20, minibatch_size=256, entropy_coef=0.01,
                    learning_rate=0.0 if broken else PPOConfig.learning_rate)
    learner = PPO(4, 4, 4, None, get_method("ppo"), cfg)
    horizon, n = 5, 64

    def play(deterministic=False):
        targets = rng.integers(0, 4, (n, horizon + 1))
        obs = np.eye(4, dtype=np.float32)[targets]
        acts, logps, values = (np.empty((n, horizon), t) for t in (np.int64, np.float32, np.float32))
        for t in range(horizon):
            acts[:, t], _, logps[:, t], values[:, t] = learner.act(obs[:, t], None, deterministic)
        values = np.concatenate([values, learner.bootstrap_value(obs[:, -1], None)[:, None]], axis=1)
        rewards = (acts == targets[:, :horizon]).astype(np.float32)
        return Collection(obs, None, acts, logps, values, rewards), rewards.mean()

    for _ in range(40):
        learner.update(play()[0], rng)
    return float(play(deterministic=True)[1])


def test_discrete_ppo_learns_a_contextual_choice():
    """The threshold comes from 20 seeds; a learning rate of 0 falls below it
    (results/test_distributions/)."""
    accuracy = categorical_accuracy(0)
    assert accuracy >= threshold("ppo_categorical", "greedy_accuracy"), accuracy


@needs_gfootball
def test_pool_shooters_load_act_and_repeat(pool):
    a, b = (football_shooters.load_shooter(2, pool, seed=7) for _ in range(2))
    obs = np.zeros(14, np.float32)
    acts = [a.act(obs) for _ in range(50)]
    assert acts == [b.act(obs) for _ in range(50)]  # same seed, same dice
    assert all(0 <= x < 11 for x in acts) and len(set(acts)) > 3  # a stochastic policy over 11 actions
    assert a.label == "pi_2"
    meta = json.loads((pool / "pool.json").read_text()) if (pool / "pool.json").exists() else None
    assert meta is None  # make_pool trains pairs directly; the command writes pool.json (next test)


@needs_gfootball
def test_train_command_writes_the_manifest_and_resumes(tmp_path):
    out = tmp_path / "pool"
    argv = ["train", "--out", str(out), "--pairs", "3", "--iterations", "1", "--workers", "1"]
    assert football_pool.main(argv) == 0
    manifest = json.loads((out / "pool.json").read_text())
    assert manifest["pairs"]["3"]["steps"] == 16 * 150 and manifest["config"]["iterations"] == 1
    assert manifest["train_shooters"] == [0, 0, 1, 2]
    before = football_shooters.shooter_path(out, 3).stat().st_mtime_ns
    assert football_pool.main(argv) == 0  # resumes: pair 3 is done, nothing is retrained
    assert football_shooters.shooter_path(out, 3).stat().st_mtime_ns == before
    with pytest.raises(SystemExit, match="another config"):
        football_pool.main([*argv[:-4], "--iterations", "2", "--workers", "1"])


@needs_gfootball
def test_unknown_shooter_and_damaged_pool_are_named(pool, tmp_path):
    with pytest.raises(ValueError, match=r"shooter id 12 is not in the pool .* holds 0, 1, 2"):
        football_shooters.load_shooter(12, pool)
    with pytest.raises(ValueError, match="int >= 0"):
        football_shooters.load_shooter(-1, pool)
    bad = damaged_pool(pool, tmp_path / "bad")
    with pytest.raises(CheckpointError, match=r"shooter_3\.safetensors is not a readable safetensors"):
        football_shooters.load_shooter(3, bad)
    with pytest.raises(CheckpointError, match="not a football shooter"):
        football_shooters.load_shooter(4, bad)
    for text in ("0,x", "0,10", ""):
        with pytest.raises(ValueError, match="shooter ids"):
            football_shooters.parse_shooter_ids(text)


@needs_gfootball
def test_football_study_writes_a_checkpoint_the_graph_loads(pool, tmp_path):
    out = tmp_path / "study"
    # the preset's protocol, cut to one short collection (a few thousand engine steps in all)
    cfg = StudyConfig.for_env("football", methods=("ppo+mpr-nors",), seeds=(0,), total_steps=600,
                              num_envs=4, test_every=600, test_episodes=2, num_sample=2, mds_episodes=1,
                              pool=str(pool))
    run_study(cfg, out, train_run, workers=1, quiet=True)
    run = out / "runs" / "ppo+mpr-nors" / "seed_0"
    result = json.loads((run / "result.json").read_text())
    assert result["steps"] == 600
    with np.load(run / "analysis.npz") as a:
        d2 = a["d2"][0]
        assert a["initial_tables"].shape == (4, 12, 11) and a["initial_tables"][0].sum() == 2 * 150
        assert a["z_mds"].shape[:2] == (10, 1)  # pi_0, pi_1, pi_2 and the seven test shooters
    assert d2.shape == (4, 4) and np.allclose(d2, d2.T) and np.all(np.diag(d2) == 0)
    learner, meta = load_learner(run / "checkpoint.safetensors", "football")
    assert meta["opponents"] == ["pi_0", "pi_0", "pi_1", "pi_2"]
    assert len(meta["reference_representations"]) == 4
    assert meta["reference_representations"][0] == meta["reference_representations"][1]
    for f in ("summary.csv", "curves.png", "heatmaps.png", "mds.png"):
        assert (out / f).is_file(), f


@pytest.mark.parametrize("args, message", [
    (["--test-opponent", "12"], "shooter ids in 0..9"),
    (["--test-opponent", "3,4"], "one shooter id"),
    (["--train-opponents", "0,a"], "comma list of shooter ids"),
    (["--methods", "dqn"], "does not run on football"),
])
def test_bad_football_command_lines_are_named(tmp_path, capsys, args, message):
    with pytest.raises(SystemExit):
        main(["--env", "football", "--out", str(tmp_path / "x"), *args])
    assert message in capsys.readouterr().err


def test_pool_option_is_for_football_only(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["--out", str(tmp_path / "x"), "--pool", str(tmp_path)])
    assert "--pool is for --env football" in capsys.readouterr().err


@needs_gfootball
def test_report_writes_the_diversity_table_heatmaps_and_d2(pool, tmp_path):
    out = tmp_path / "report"
    assert football_pool.main(["report", "--pool", str(pool), "--out", str(out), "--episodes", "1"]) == 0
    table = (out / "diversity.md").read_text()
    assert table.count("| pi_") == 10 and "| idle | random | gk_0 | gk_5 | gk_9 |" in table
    d2 = np.loadtxt(out / "d2.csv", delimiter=",", skiprows=1)
    assert d2.shape == (10, 10) and np.allclose(d2, d2.T) and np.all(d2[~np.eye(10, dtype=bool)] > 0)
    meta = json.loads((out / "report.json").read_text())
    assert len(meta["same_shooter_d2"]) == 10 and meta["episodes"] == 1
    for f in ("heatmaps.png", "marginals.png", "d2.png", "diversity.csv"):
        assert (out / f).stat().st_size > 0, f


@needs_gfootball
@pytest.mark.parametrize("flag, value", [("--epochs", "0"), ("--learning-rate", "0"),
                                         ("--entropy-coef", "-1"), ("--iterations", "0")])
def test_bad_pool_training_settings_are_named(tmp_path, capsys, flag, value):
    with pytest.raises(SystemExit):
        football_pool.main(["train", "--out", str(tmp_path / "pool"), flag, value])
    assert "--epochs >= 1, --learning-rate > 0" in capsys.readouterr().err
    assert not (tmp_path / "pool").exists()
