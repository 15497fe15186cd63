"""The oracle methods: what each env tells the ego, that its networks take it where z joins, that a study runs
them, and that the graph refuses their checkpoints (the loader, and agent_node at start)."""
import json
import subprocess
import sys

import numpy as np
import pytest
import torch
from conftest import REPO, graph_env, needs_gfootball

from mpr_ros.buffer import EpisodeBuffer
from mpr_ros.checkpoint import CheckpointError, load_checkpoint
from mpr_ros.envs import football, keep, push
from mpr_ros.learners.dqn import DQN, DQNConfig
from mpr_ros.learners.ppo import PPO, PPOConfig
from mpr_ros.methods import get_method
from mpr_ros.policy import load_learner
from mpr_ros.studies import football as football_study
from mpr_ros.studies import keep as keep_study
from mpr_ros.studies import push as push_study
from mpr_ros.studies.config import StudyConfig

DOMAIN = 221  # this module's one node process (the other graph tests use 1..214)
PUSH_TINY = dict(total_steps=3000, test_every=1000, test_episodes=4, num_sample=20, mds_episodes=3,
                 dqn=DQNConfig(learning_starts=400, buffer_episodes=200))
KEEP_TINY = dict(total_steps=3200, num_envs=16, test_every=1600, test_episodes=8, num_sample=4,
                 mds_episodes=2, num_projections=10,
                 ppo=PPOConfig(update_iterations=4, minibatch_size=128, encoder_updates=2,
                               buffer_episodes=64))
FOOTBALL_TINY = dict(total_steps=600, num_envs=4, test_every=600, test_episodes=2, num_sample=2,
                     mds_episodes=1)


# --- what each env tells --------------------------------------------------------------------------

def test_push_tells_d_scaled_to_the_unit_interval():
    paper = np.array([*push.TRAIN_THRESHOLDS, push.TEST_THRESHOLD])
    told = push_study.told_d(paper)
    assert told.shape == (5, 1) and told.dtype == np.float32
    assert np.all((told >= 0) & (told <= 1))
    lo, hi = push_study.ORACLE_D_RANGE
    assert told[-1, 0] == np.float32((push.TEST_THRESHOLD - lo) / (hi - lo)) == np.float32(0.5)
    assert len(np.unique(told)) == 5  # every defender told apart


def test_keep_tells_sin_cos_distance_and_force():
    told = keep_study.told_pullers([(90.0, 2.0, 1.7), (-180.0, 0.0, 0.2), (0.0, 1.0, 0.95)])
    np.testing.assert_allclose(told, [[1, 0, 1, 1], [0, -1, 0, 0], [0, 1, 0.5, 0.5]], atol=1e-6)
    rng = np.random.default_rng(0)
    random_test = keep.sample_test_opponents(1000, rng)
    for opponents in (random_test, np.array(keep.TRAIN_OPPONENTS), np.array(keep.UNSEEN_OPPONENTS)):
        told = keep_study.told_pullers(opponents)
        assert told.shape == (len(opponents), 4)
        np.testing.assert_allclose(told[:, 0] ** 2 + told[:, 1] ** 2, 1.0, atol=1e-5)
        assert np.all((told[:, 2:] >= 0) & (told[:, 2:] <= 1))
    np.testing.assert_allclose(np.degrees(np.arctan2(*keep_study.told_pullers(random_test)[:, :2].T)),
                               random_test[:, 0], atol=1e-3)


def test_football_tells_the_previous_shooter_action_one_hot():
    actions = np.random.default_rng(1).integers(0, football_study.NUM_OPPONENT_ACTIONS, (3, 20))
    assert np.all(football_study.told_previous_action(actions, 0) == 0)
    for t in range(1, 21):
        told = football_study.told_previous_action(actions, t)
        assert told.shape == (3, 11) and np.all(told.sum(axis=1) == 1)
        assert np.all(told.argmax(axis=1) == actions[:, t - 1])
    assert len(football_study.TOLD_LABELS) == len(football.SHOOTER_ACTIONS)


@needs_gfootball
def test_football_rollout_tells_what_the_shooter_did_last_step():
    torch.manual_seed(0)
    learner = PPO(football.OBS_DIM, football_study.NUM_ACTIONS, football_study.NUM_OPPONENT_ACTIONS, None,
                  get_method("ppo+oracle"), PPOConfig(), len(football_study.TOLD_LABELS))
    from mpr_ros.envs import football_shooters
    match = football.FootballMatch(seed=0)
    try:
        shooters = [football_shooters.load_shooter(i, seed=i) for i in (0, 3)]
        played = football_study.rollout(match, learner, shooters, np.array([0, -1]), np.random.default_rng(0))
    finally:
        match.close()
    assert np.all(played.z[:, 0] == 0)
    prev = played.episodes.opponent_actions
    np.testing.assert_array_equal(played.z[:, 1:].argmax(axis=2), prev)
    assert np.all(played.z[:, 1:].sum(axis=2) == 1)
    np.testing.assert_array_equal(played.collection.z, played.z)


# --- the networks take it --------------------------------------------------------------------------

def test_the_q_network_takes_the_told_vector():
    torch.manual_seed(0)
    learner = DQN(push.OBS_DIM, push.NUM_ACTIONS, push.NUM_ACTIONS, get_method("dqn+oracle"), told_dim=1)
    assert learner.phi is None and learner.q.embedding_dim == 1
    obs = torch.randn(50, push.OBS_DIM)
    with torch.no_grad():
        near, far = (learner.q(obs, torch.full((50, 1), v)) for v in (0.1, 1.0))
    assert not torch.allclose(near, far)
    with pytest.raises(ValueError, match="told vector"):
        DQN(push.OBS_DIM, push.NUM_ACTIONS, push.NUM_ACTIONS, get_method("dqn+oracle"))
    with pytest.raises(ValueError, match="told vector"):
        DQN(push.OBS_DIM, push.NUM_ACTIONS, push.NUM_ACTIONS, get_method("dqn"), told_dim=1)


def test_the_dqn_update_trains_on_the_stored_told_vector():
    """Two buffers alike but for the told vector: the Q-network's weights on the told input move only where
    it is not zero."""
    env = push.PushBatch(8, seed=0)
    updated = []
    for told_value in (0.0, 1.0):
        torch.manual_seed(0)
        learner = DQN(push.OBS_DIM, push.NUM_ACTIONS, push.NUM_ACTIONS, get_method("dqn+oracle"), told_dim=1)
        initial = learner.q.body[0].weight[:, -1].detach().clone()
        played = push_study.rollout(env, None, np.full(8, 0.5), np.zeros(8, int), 1.0,
                                    np.random.default_rng(0))
        buffer = EpisodeBuffer(16, env.config.episode_length, push.OBS_DIM, told_dim=1)
        played.episodes.told = np.full((8, env.config.episode_length + 1, 1), told_value, np.float32)
        buffer.add(played.episodes)
        assert np.all(buffer.get(np.arange(8)).told == told_value)
        learner.update(buffer, None, np.random.default_rng(1))
        moved = learner.q.body[0].weight[:, -1] - initial
        updated.append(moved.detach())
    assert torch.all(updated[0] == 0) and torch.any(updated[1] != 0)


def test_the_push_rollout_tells_the_oracle_its_defender():
    torch.manual_seed(0)
    learner = DQN(push.OBS_DIM, push.NUM_ACTIONS, push.NUM_ACTIONS, get_method("dqn+oracle"), told_dim=1)
    d = np.array([0.1, 0.3, 0.75, 1.0])
    played = push_study.rollout(push.PushBatch(4, seed=0), learner, d, np.arange(4), 0.1,
                                np.random.default_rng(0))
    np.testing.assert_array_equal(played.z[:, :, 0], np.repeat(d[:, None], 26, axis=1).astype(np.float32))
    np.testing.assert_array_equal(played.episodes.told, played.z)
    plain = DQN(push.OBS_DIM, push.NUM_ACTIONS, push.NUM_ACTIONS, get_method("dqn"))
    assert push_study.rollout(push.PushBatch(4, seed=0), plain, d, np.arange(4), 0.1,
                              np.random.default_rng(0)).episodes.told is None


def test_the_policy_takes_the_told_vector():
    torch.manual_seed(0)
    learner = PPO(keep.OBS_DIM, keep.ACTION_DIM, keep.ACTION_DIM, 1.0, get_method("ppo+oracle"),
                  PPOConfig(), len(keep_study.TOLD_LABELS))
    obs = torch.randn(50, keep.OBS_DIM)
    a, b = (torch.as_tensor(keep_study.told_pullers(np.tile(o, (50, 1)))) for o in keep.TRAIN_OPPONENTS[:2])
    with torch.no_grad():
        assert not torch.allclose(learner.policy(obs, a), learner.policy(obs, b))
        assert not torch.allclose(learner.value(obs, a), learner.value(obs, b))


# --- study runs, and the graph's loader ------------------------------------------------------------

def refused(checkpoint, env):
    with pytest.raises(CheckpointError) as caught:
        load_learner(checkpoint, env)
    return str(caught.value)


@pytest.fixture(scope="module")
def push_oracle_run(tmp_path_factory):
    """(result, run folder) of a short dqn+oracle run."""
    out = tmp_path_factory.mktemp("push_oracle")
    cfg = StudyConfig(methods=("dqn+oracle",), seeds=(0,), **PUSH_TINY)
    return push_study.train_run(cfg, "dqn+oracle", 0, out), out / "runs" / "dqn+oracle" / "seed_0"


@pytest.mark.study
def test_push_oracle_study_run_writes_its_folder_and_is_refused_by_the_graph(push_oracle_run):
    result, run = push_oracle_run
    assert result["steps"] >= 3000 and json.loads((run / "result.json").read_text()) == result
    assert len((run / "metrics.csv").read_text().splitlines()) == 1 + 3
    with np.load(run / "analysis.npz") as a:
        assert a["d2"].shape == (1, 4, 4) and "z_train" not in a.files
    tensors, meta = load_checkpoint(run / "checkpoint.safetensors")
    assert meta["method"] == "dqn+oracle" and meta["told_labels"] == ["d_scaled"]
    assert meta["reference_representations"] is None and not any(k.startswith("phi.") for k in tensors)
    assert tensors["q.body.0.weight"].shape[1] == DQNConfig().hidden_size + 1
    message = refused(run / "checkpoint.safetensors", "push")
    assert "'dqn+oracle' is an oracle" in message and "agent_node cannot run it" in message


@pytest.mark.graph
def test_agent_node_refuses_an_oracle_checkpoint_at_start_in_one_line(push_oracle_run):
    _, run = push_oracle_run
    proc = subprocess.run([sys.executable, "-m", "mpr_ros.nodes.agent_node", "--ros-args",
                           "-p", f"checkpoint:={run / 'checkpoint.safetensors'}"], cwd=REPO,
                          env=graph_env(DOMAIN), capture_output=True, text=True, timeout=60)
    out = proc.stdout + proc.stderr
    errors = [line for line in out.splitlines() if "[ERROR]" in line]
    assert proc.returncode == 1 and "Traceback" not in out, out
    assert len(errors) == 1 and "method 'dqn+oracle' is an oracle" in errors[0], out


@pytest.mark.study
@pytest.mark.parametrize("env, study, tiny", [("keep", keep_study, KEEP_TINY),
                                              pytest.param("football", football_study, FOOTBALL_TINY,
                                                           marks=needs_gfootball)])
def test_ppo_oracle_study_run_writes_its_folder_and_is_refused_by_the_graph(tmp_path, env, study, tiny):
    cfg = StudyConfig.for_env(env, methods=("ppo+oracle",), seeds=(0,), **tiny)
    result = study.train_run(cfg, "ppo+oracle", 0, tmp_path)
    run = tmp_path / "runs" / "ppo+oracle" / "seed_0"
    assert result["steps"] == tiny["total_steps"] and (run / "metrics.csv").is_file()
    _, meta = load_checkpoint(run / "checkpoint.safetensors")
    assert meta["told_labels"] == list(study.TOLD_LABELS)
    assert "'ppo+oracle' is an oracle" in refused(run / "checkpoint.safetensors", env)
