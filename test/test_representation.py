"""representation.py: one loss dispatch for every learner, and PhiConfig inside the configs that every stored
checkpoint and results folder still loads."""
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from mpr_ros.buffer import EpisodeBatch
from mpr_ros.checkpoint import load_checkpoint
from mpr_ros.encoder import Phi, PhiGRU
from mpr_ros.fit import FitConfig
from mpr_ros.football_pool import PoolConfig
from mpr_ros.learners.dqn import DQNConfig
from mpr_ros.learners.ppo import PPOConfig
from mpr_ros.policy import SHIPPED_CHECKPOINT, load_learner
from mpr_ros.representation import PhiConfig, metric_loss, representation_loss
from mpr_ros.study import StudyConfig

REPO = Path(__file__).resolve().parents[1]
STORED_CHECKPOINTS = sorted([*(REPO / "mpr_ros" / "data").rglob("*.safetensors"),
                             *(REPO / "results").rglob("*.safetensors")])
STUDY_CONFIGS = sorted(p for p in (REPO / "results").rglob("config.json")
                       if "methods" in json.loads(p.read_text()))
POOL_MANIFESTS = sorted([*(REPO / "mpr_ros" / "data").rglob("pool.json"),
                         *(REPO / "results").rglob("pool.json")])


def _batch(labels, opponent_actions, horizon=4):
    n = len(labels)
    return EpisodeBatch(obs=np.zeros((n, horizon + 1, 3), np.float32),
                        actions=np.zeros((n, horizon), np.int64), rewards=np.zeros((n, horizon), np.float32),
                        opponent_actions=opponent_actions, labels=np.asarray(labels))


def test_the_learners_defaults_are_the_papers():
    assert DQNConfig().phi == PhiConfig(hidden_size=128, embedding_dim=32, learning_rate=1e-3)
    assert PPOConfig().phi == PhiConfig(hidden_size=32, embedding_dim=32, learning_rate=3e-4)
    assert FitConfig().phi == DQNConfig().phi


@pytest.mark.parametrize("cls", [DQNConfig, PPOConfig, FitConfig])
def test_configs_store_flat_and_read_flat_or_nested(cls):
    made = cls(phi=PhiConfig(hidden_size=16, embedding_dim=8, learning_rate=0.5, triplet_margin=2.0))
    flat = made.to_dict()
    assert "phi" not in flat and json.loads(json.dumps(flat)) == flat
    assert cls.from_dict(flat) == made
    nested = {k: v for k, v in flat.items() if k not in cls.PHI_KEYS.values()}
    assert cls.from_dict({**nested, "phi": {"hidden_size": 16, "embedding_dim": 8, "learning_rate": 0.5,
                                            "triplet_margin": 2.0}}) == made
    # a key missing from an old file takes the learner's own default, not another learner's
    partial = {k: v for k, v in flat.items() if k != cls.PHI_KEYS["learning_rate"]}
    assert cls.from_dict(partial).phi.learning_rate == cls().phi.learning_rate
    with pytest.raises(TypeError):
        cls.from_dict({**flat, "no_such_setting": 1})


def test_stored_learner_configs_keep_their_flat_names():
    assert set(DQNConfig().to_dict()) >= {"encoder_learning_rate", "encoder_hidden_size", "embedding_dim",
                                          "triplet_margin", "learning_rate", "hidden_size"}
    assert set(PPOConfig().to_dict()) >= {"encoder_learning_rate", "encoder_hidden_size", "embedding_dim",
                                          "triplet_margin", "encoder_updates", "encoder_batch_size"}
    assert {"learning_rate", "hidden_size", "embedding_dim"} <= set(FitConfig().to_dict())


@pytest.mark.parametrize("path", STORED_CHECKPOINTS, ids=lambda p: str(p.relative_to(REPO)))
def test_every_stored_checkpoints_config_loads_and_writes_back_unchanged(path):
    _, metadata = load_checkpoint(path)
    for key, cls in (("dqn", DQNConfig), ("ppo", PPOConfig)):
        if key in metadata:
            stored = metadata[key]
            config = cls.from_dict(stored)
            assert {k: config.to_dict()[k] for k in stored} == stored
            assert config.phi.embedding_dim == stored["embedding_dim"]
            assert config.phi.hidden_size == stored["encoder_hidden_size"]


def test_the_shipped_checkpoint_builds_its_phi_from_the_flat_config():
    learner, metadata = load_learner(SHIPPED_CHECKPOINT)
    assert isinstance(learner.phi, Phi)
    assert learner.phi.lstm.hidden_size == metadata["dqn"]["encoder_hidden_size"]
    assert learner.config.phi.hidden_size == metadata["dqn"]["encoder_hidden_size"]
    assert learner.phi.embedding_dim == metadata["dqn"]["embedding_dim"]


@pytest.mark.parametrize("path", STUDY_CONFIGS, ids=lambda p: str(p.relative_to(REPO)))
def test_every_committed_study_config_loads_and_writes_back_its_learner_configs(path):
    stored = json.loads(path.read_text())
    config = StudyConfig.from_dict(stored).to_dict()
    for key in ("dqn", "ppo"):
        if key in stored:
            assert {k: config[key][k] for k in stored[key]} == stored[key]


@pytest.mark.parametrize("path", POOL_MANIFESTS, ids=lambda p: str(p.relative_to(REPO)))
def test_the_football_pools_config_loads_unchanged(path):
    # football_pool compares a manifest's config with PoolConfig.to_dict() as stored: it must match exactly
    stored = json.loads(path.read_text())["config"]
    assert PoolConfig.from_dict(stored).to_dict() == stored


def test_metric_loss_pairs_each_episode_with_the_next():
    z = torch.randn(4, 5, 3)
    labels = np.array([0, 1, 1, 2])
    d2 = np.array([[0.0, 1.0, 2.0], [1.0, 0.0, 3.0], [2.0, 3.0, 0.0]])
    partner = [3, 0, 1, 2]
    expected = metric_loss(z, z[partner], torch.tensor([2.0, 1.0, 0.0, 3.0]))
    got = representation_loss("metric", None, z, _batch(labels, np.zeros((4, 4), np.int64)), d2,
                              np.random.default_rng(0), 1.0)
    torch.testing.assert_close(got, expected)
    with pytest.raises(ValueError, match="d2 matrix"):
        representation_loss("metric", None, z, _batch(labels, None), None, np.random.default_rng(0), 1.0)


def test_a_batch_of_one_opponent_gives_a_triplet_loss_that_changes_nothing():
    phi = PhiGRU(3, 8, 4)
    before = {k: v.clone() for k, v in phi.state_dict().items()}
    optimizer = torch.optim.Adam(phi.parameters(), lr=1.0)
    batch = _batch([2, 2, 2], None)
    z, _ = phi(torch.as_tensor(batch.obs))
    loss = representation_loss("triplet", phi, z, batch, None, np.random.default_rng(0), 1.0)
    assert loss.item() == 0.0
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    assert all(torch.equal(v, before[k]) for k, v in phi.state_dict().items())


def test_action_loss_classifies_discrete_and_regresses_continuous_opponent_actions():
    rng = np.random.default_rng(0)
    discrete = Phi(3, 8, 2, 4, num_opponent_actions=5)
    batch = _batch([0, 1], rng.integers(0, 5, (2, 4)))
    z, _ = discrete(torch.as_tensor(batch.obs))
    logits = discrete.predict_opponent_action(z[:, :-1])
    expected = torch.nn.functional.cross_entropy(logits.reshape(-1, 5),
                                                 torch.as_tensor(batch.opponent_actions).reshape(-1))
    torch.testing.assert_close(representation_loss("action", discrete, z, batch, None, rng, 1.0), expected)
    continuous = PhiGRU(3, 8, 4, opponent_action_dim=2)
    batch = _batch([0, 1], rng.normal(size=(2, 4, 2)).astype(np.float32))
    z, _ = continuous(torch.as_tensor(batch.obs))
    torch.testing.assert_close(representation_loss("action", continuous, z, batch, None, rng, 1.0),
                               torch.nn.functional.mse_loss(continuous.predict_opponent_action(z[:, :-1]),
                                                            torch.as_tensor(batch.opponent_actions)))
    with pytest.raises(ValueError, match="unknown representation loss"):
        representation_loss("telepathy", continuous, z, batch, None, rng, 1.0)
