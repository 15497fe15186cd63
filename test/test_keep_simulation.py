"""Keep's pieces of the graph's ROS-free core: Simulation, the numpy GRU stepper, load_learner, make_actor."""
import numpy as np
import pytest
import torch

from mpr_ros.checkpoint import CheckpointError
from mpr_ros.encoder import PhiGRU, PhiGRUStepper
from mpr_ros.envs import keep
from mpr_ros.learners.ppo import PPOConfig
from mpr_ros.policy import EpisodeEncoder, load_learner
from mpr_ros.simulation import Simulation, evaluate_in_process, make_actor, parse_opponents
from mpr_ros.studies.config import StudyConfig
from mpr_ros.studies.keep import train_run


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    out = tmp_path_factory.mktemp("keep")
    cfg = StudyConfig.for_env("keep", methods=("ppo+mpr-nors",), seeds=(0,), total_steps=3200, num_envs=16,
                              test_every=1600, test_episodes=4, num_sample=4, mds_episodes=2,
                              num_projections=10,
                              ppo=PPOConfig(update_iterations=2, minibatch_size=64, encoder_updates=2))
    train_run(cfg, "ppo+mpr-nors", 0, out)
    return out / "runs" / "ppo+mpr-nors" / "seed_0" / "checkpoint.safetensors"


def test_gru_stepper_equals_phi_forward():
    torch.manual_seed(0)
    phi = PhiGRU(keep.OBS_DIM)
    obs = torch.randn(1, 30, keep.OBS_DIM)
    with torch.no_grad():
        expected, _ = phi(obs)
    stepper, state = PhiGRUStepper(phi), None
    for t in range(30):
        z, state = stepper.step(obs[0, t].numpy(), state)
        np.testing.assert_allclose(z, expected[0, t].numpy(), atol=2e-6)


def test_parse_keep_opponents():
    assert parse_opponents("keep", "train") == keep.TRAIN_OPPONENTS
    assert parse_opponents("keep", "unseen") == keep.UNSEEN_OPPONENTS
    assert parse_opponents("keep", "test") == ()
    assert parse_opponents("keep", "(45,1,0.5)") == ((45.0, 1.0, 0.5),)
    for bad in ("", "(45,1)", "(0,1,5)", "0.5"):
        with pytest.raises(ValueError):
            parse_opponents("keep", bad)


def test_keep_simulation_is_seeded_draws_random_test_opponents_and_checks_actions():
    def play(seed):
        sim = Simulation("keep", "test", seed)
        out = []
        for _ in range(4):
            e, label, obs = sim.start_episode()
            assert obs.shape == (keep.OBS_DIM,)
            done, total = False, 0.0
            while not done:
                obs, joint, r, done = sim.step(np.array([0.5, -0.5]))
                total += r
            assert len(joint) == 4 and joint[:2] == (0.5, -0.5)
            out.append((label, total))
        return out
    a = play(0)
    assert a == play(0) and a != play(1)
    assert len({label for label, _ in a}) == 4  # a new random opponent every episode
    sim = Simulation("keep", "train", 0)
    sim.start_episode()
    assert sim.opponent.triple in keep.TRAIN_OPPONENTS
    for bad, match in ((np.zeros(3), r"shape \(2,\)"), (np.array([2.5, 0.0]), "within"),
                       (np.array([np.nan, 0.0]), "finite")):
        with pytest.raises(ValueError, match=match):
            sim.step(bad)


def test_keep_checkpoint_drives_the_in_process_graph_reference(checkpoint):
    learner, meta = load_learner(checkpoint, "keep")
    assert meta["env"] == "keep" and learner.phi is not None
    returns = evaluate_in_process(learner, Simulation("keep", "test", 3), 2)
    assert returns == evaluate_in_process(learner, Simulation("keep", "test", 3), 2)
    assert all(np.isfinite(returns))
    encoder = EpisodeEncoder(learner, meta)
    z = encoder.step(np.zeros(keep.OBS_DIM))
    assert z.shape == (32,) and encoder.nearest(z).opponent in meta["opponents"]
    force = make_actor(learner).act(np.zeros(keep.OBS_DIM), z, 0.0, np.random.default_rng(0))
    assert force.shape == (2,) and np.all(np.abs(force) <= keep.KeepConfig().max_force)
    with pytest.raises(CheckpointError, match="is for env 'keep'"):
        load_learner(checkpoint, "push")
