"""The ROS-free core of the graph: Simulation, evaluate_in_process, load_learner, nearest_opponent."""
import numpy as np
import pytest

from mpr_ros.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from mpr_ros.policy import SHIPPED_CHECKPOINT, EpisodeEncoder, load_learner, nearest_opponent
from mpr_ros.simulation import Simulation, evaluate_in_process, parse_opponents


def test_parse_opponents():
    assert parse_opponents("push", "train") == (0.1, 0.3, 0.75, 1.0)
    assert parse_opponents("push", "test") == (0.5,)
    assert parse_opponents("push", "0.1, 0.3") == (0.1, 0.3)
    for bad in ("", "x", "-1", "nan"):
        with pytest.raises(ValueError):
            parse_opponents("push", bad)
    with pytest.raises(ValueError, match="unknown env 'soccer'; expected one of push, keep, football"):
        Simulation("soccer")


def test_simulation_is_seeded_and_samples_opponents():
    def play(seed):
        sim = Simulation("push", "train", seed)
        out = []
        for _ in range(8):
            e, label, obs = sim.start_episode()
            done, total = False, 0.0
            while not done:
                obs, joint, r, done = sim.step(2)
                total += r
            assert sim.t == sim.episode_length == 25
            out.append((e, label, total))
        return out
    a, b = play(0), play(0)
    assert a == b and [x[0] for x in a] == list(range(8))
    assert len({x[1] for x in a}) > 1
    assert play(1) != a
    sim = Simulation()
    with pytest.raises(RuntimeError):
        sim.step(0)
    sim.start_episode()
    with pytest.raises(ValueError):
        sim.step(7)


def test_load_learner_and_in_process_evaluation():
    learner, meta = load_learner(SHIPPED_CHECKPOINT)
    assert meta["env"] == "push" and learner.phi is not None
    returns = evaluate_in_process(learner, Simulation("push", "0.5", 0), 2)
    assert returns == evaluate_in_process(learner, Simulation("push", "0.5", 0), 2)
    assert all(np.isfinite(returns))


def test_load_learner_rejects(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        load_learner(tmp_path / "missing.safetensors")
    damaged = tmp_path / "damaged.safetensors"
    damaged.write_bytes(SHIPPED_CHECKPOINT.read_bytes()[:4000])
    with pytest.raises(CheckpointError):
        load_learner(damaged)
    tensors, meta = load_checkpoint(SHIPPED_CHECKPOINT)
    save_checkpoint(tmp_path / "other.safetensors", tensors, {**meta, "env": "football"})
    with pytest.raises(CheckpointError, match="env 'football'"):
        load_learner(tmp_path / "other.safetensors")
    save_checkpoint(tmp_path / "plain.safetensors", tensors, {**meta, "method": "dqn"})
    with pytest.raises(CheckpointError, match="does not fit"):
        load_learner(tmp_path / "plain.safetensors")


def test_nearest_opponent():
    refs = np.array([[0.0, 0.0], [1.0, 0.0]])
    assert nearest_opponent([0.9, 0.1], refs, ["a", "b"], 0.5) == ("b", pytest.approx(np.sqrt(0.02)))
    assert nearest_opponent([5.0, 0.0], refs, ["a", "b"], 0.5) == ("unknown", 4.0)
    with pytest.raises(ValueError):
        nearest_opponent([0.0, 0.0], refs, ["a"], 1.0)


def test_episode_encoder_steps_like_phi_over_the_history():
    import torch
    learner, meta = load_learner(SHIPPED_CHECKPOINT)
    enc = EpisodeEncoder(learner, meta)
    obs = np.random.default_rng(0).normal(size=(10, 6)).astype(np.float32)
    steps = np.stack([enc.step(o) for o in obs])
    with torch.no_grad():
        full, _ = learner.phi(torch.as_tensor(obs[None]))
    np.testing.assert_allclose(steps, full[0].numpy(), atol=1e-5)
    assert enc.nearest(steps[-1]).opponent in meta["opponents"]
