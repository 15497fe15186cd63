"""The offline trainer for continuous actions: Keep's phi fitted to the sliced-Wasserstein d2 (fit.py with
Keep's description; trainer_node --bags on a Keep bag), plain pytest, no ROS graph.

Only properties that do not depend on the fit's trajectory are asserted (d2's shape and symmetry, d2 equal to
the Keep study's own computation, what the checkpoint holds and that encoder_node's loader takes it); how far
the metric loss falls and the rank correlation rises are measured, not asserted (the report of issue 12,
part 4, gives the figures).
"""
import dataclasses

import numpy as np
import pytest
import torch
from rclpy.serialization import serialize_message

from msg_bridge.bag import BagWriter
from msg_bridge.contract import episode_event, pack_step
from msg_bridge.qos import STEP_QOS
from mpr_ros.checkpoint import load_checkpoint, save_checkpoint
from mpr_ros.encoder import PhiGRU
from mpr_ros.envs import env_spec, keep
from mpr_ros.episodes import Episode
from mpr_ros.fit import FitConfig, fit, sample_scale, write_checkpoint
from mpr_ros.learners.dqn import DQN, DQNConfig
from mpr_ros.learners.ppo import PPO, PPOConfig
from mpr_ros.methods import get_method
from mpr_ros.nodes.bag_training import fit_from_bags
from mpr_ros.offline import fit_labels
from mpr_ros.policy import load_learner
from mpr_ros.simulation import Simulation
from mpr_ros.studies.keep import rollout

F64 = "std_msgs/msg/Float64MultiArray"
STATUS = "diagnostic_msgs/msg/DiagnosticStatus"
SPEC = env_spec("keep")
TRAIN_LABELS = sorted(keep.Puller.of(t).label for t in keep.TRAIN_OPPONENTS)


def keep_episodes(per_label: int, seed: int) -> list[Episode]:
    """Random-keeper Keep episodes against the 4 training pullers (the study's NoRS sampling episodes)."""
    train = np.asarray(keep.TRAIN_OPPONENTS)
    labels = np.repeat(np.arange(len(train)), per_label)
    env = keep.KeepBatch(len(labels), seed=seed)
    out = rollout(env, None, train[labels], labels, np.random.default_rng(seed)).episodes
    names = [keep.Puller.of(t).label for t in train]
    return [Episode(out.obs[i], out.actions[i], out.opponent_actions[i], names[labels[i]], i)
            for i in range(len(labels))]


def keep_study_checkpoint(path, seed: int = 0):
    """An untrained PPO+MPR-NoRS Keep checkpoint with the Keep study's metadata keys (its train_run's)."""
    torch.manual_seed(seed)
    config = PPOConfig()
    learner = PPO(keep.OBS_DIM, keep.ACTION_DIM, keep.ACTION_DIM, keep.KeepConfig().max_force,
                  get_method("ppo+mpr-nors"), config)
    save_checkpoint(path, learner.state_dict(), {
        "env": "keep", "method": "ppo+mpr-nors", "seed": seed, "ppo": config.to_dict(),
        "obs_labels": list(keep.EGO_OBS_LABELS), "action_labels": list(keep.ACTION_LABELS),
        "action_bound": keep.KeepConfig().max_force, "opponents": TRAIN_LABELS,
        "d2": np.zeros((4, 4)).tolist(), "reference_representations": np.zeros((4, 32)).tolist()})
    return path


@pytest.fixture(scope="module")
def episodes():
    return keep_episodes(25, seed=2)


def check_d2(d2):
    assert d2.shape == (4, 4) and np.allclose(d2, d2.T)
    assert np.all(np.diag(d2) == 0)
    assert np.all(d2[~np.eye(4, dtype=bool)] > 0)


def test_keep_fit_uses_the_studys_d2_and_writes_a_checkpoint_encoder_node_loads(tmp_path, episodes):
    torch.set_num_threads(1)
    start = keep_study_checkpoint(tmp_path / "start.safetensors")
    config = FitConfig(epochs=3, batch_size=32, seed=5)
    result = fit(episodes, config, start=start, spec=SPEC)
    assert result.labels == TRAIN_LABELS and result.tables is None
    check_d2(result.d2)
    # the Keep study's d2: (a, a_o) samples per opponent, each agent's force divided by its bound, the
    # projections drawn once from the seed
    from mpr_ros.distance import random_projections, sw_d2_matrix
    samples = [np.concatenate([np.concatenate([e.actions, e.opponent_actions], axis=1)
                               for e in episodes if e.label == lab]) for lab in TRAIN_LABELS]
    projections = random_projections(4, config.num_projections, np.random.default_rng(config.seed))
    assert np.allclose(result.d2, sw_d2_matrix(samples, projections, sample_scale(SPEC)))
    assert isinstance(result.phi, PhiGRU) and result.phi.gru.hidden_size == PPOConfig().phi.hidden_size
    assert len(result.eval_losses) == len(result.correlations) == 4
    assert np.all(np.isfinite(result.eval_losses)) and result.reference_representations.shape == (4, 32)

    out = write_checkpoint(tmp_path / "phi.safetensors", result, env="keep", obs_labels=SPEC.obs_labels)
    tensors, meta = load_checkpoint(out)
    start_tensors, start_meta = load_checkpoint(start)
    assert set(meta) >= set(start_meta) | {"fit"}
    assert meta["ppo"] == start_meta["ppo"] and meta["action_bound"] == start_meta["action_bound"]
    assert meta["opponents"] == TRAIN_LABELS and np.allclose(meta["d2"], result.d2)
    assert set(tensors) == set(start_tensors)
    for k in tensors:  # policy.*, value.*, log_std kept; phi.* refitted
        assert torch.equal(tensors[k], start_tensors[k]) or k.startswith("phi.")
    assert any(not torch.equal(tensors[k], start_tensors[k]) for k in tensors if k.startswith("phi."))
    learner, meta2 = load_learner(out, "keep")  # what encoder_node and agent_node do
    assert isinstance(learner, PPO) and learner.phi is not None
    assert meta2["reference_representations"] == meta["reference_representations"]


def test_fresh_keep_fit_builds_the_ppo_learners_gru(tmp_path, episodes):
    result = fit(episodes[::3], FitConfig(epochs=1, seed=1), spec=SPEC)
    assert isinstance(result.phi, PhiGRU) and result.phi.embedding_dim == 32
    _, meta = load_checkpoint(write_checkpoint(tmp_path / "fresh.safetensors", result, env="keep",
                                               obs_labels=SPEC.obs_labels))
    assert meta["ppo"]["encoder_hidden_size"] == PPOConfig().phi.hidden_size
    assert meta["action_bound"] == SPEC.action_bound and meta["action_labels"] == list(keep.ACTION_LABELS)
    assert "dqn" not in meta and meta["method"] == "ppo+mpr-nors"


def test_bad_keep_input_is_refused(tmp_path, episodes):
    e = episodes[0]
    with pytest.raises(ValueError, match=r"actions must have shape \(50, 2\)"):
        fit([e, dataclasses.replace(episodes[40], actions=episodes[40].actions[:, 0])], spec=SPEC)
    with pytest.raises(ValueError, match="NaN or inf"):
        fit([e, dataclasses.replace(episodes[40], opponent_actions=np.full((50, 2), np.inf))], spec=SPEC)
    torch.manual_seed(0)
    dqn = DQN(4, 5, 5, get_method("dqn+mpr-nors"), DQNConfig())
    start = tmp_path / "dqn.safetensors"
    save_checkpoint(start, dqn.state_dict(), {"env": "keep", "method": "dqn+mpr-nors",
                                              "dqn": DQNConfig().to_dict(),
                                              "obs_labels": list(keep.EGO_OBS_LABELS), "opponents": []})
    with pytest.raises(ValueError, match="no 'ppo' config"):
        fit(episodes[::5], FitConfig(epochs=1), start=start, spec=SPEC)


def keep_bag(path, opponents: str, n: int, seed: int):
    """n random-keeper episodes of the simulator core the bridge steps, written in the contract's layout
    (labels, events and joint actions as simulator_bridge publishes them)."""
    sim = Simulation("keep", opponents, seed)
    rng = np.random.default_rng(seed)
    bound = SPEC.action_bound
    with BagWriter(path) as bag:
        channels, i = {}, 0

        def write(topic, type_name, msg):
            nonlocal i
            if topic not in channels:
                channels[topic] = bag.add_topic(topic, type_name, [STEP_QOS])
            bag.write(channels[topic], serialize_message(msg), 1000 + i, 500 + i)
            i += 1

        for _ in range(n):
            e, label, obs = sim.start_episode()
            t_len = sim.episode_length
            write("/mpr/episode", STATUS, episode_event("episode_start", e, label, "keep", t_len))
            write("/mpr/observation", F64, pack_step(e, 0, SPEC.obs_labels, obs))
            ret = 0.0
            for t in range(t_len):
                obs, joint, reward, _ = sim.step(rng.uniform(-bound, bound, 2))
                ret += reward
                write("/mpr/observation", F64, pack_step(e, t + 1, SPEC.obs_labels, obs))
                write("/mpr/joint_action", F64, pack_step(e, t, SPEC.joint_action_labels, joint))
            write("/mpr/episode", STATUS, episode_event("episode_end", e, label, "keep", t_len, ret, t_len))
    return path


def test_trainer_fits_keep_from_a_bag(tmp_path):
    torch.set_num_threads(1)
    assert sorted(fit_labels("keep", "train", ())) == TRAIN_LABELS
    bag = keep_bag(tmp_path / "keep_bag", "train", 24, seed=3)
    start = keep_study_checkpoint(tmp_path / "start.safetensors")
    out = tmp_path / "phi.safetensors"
    lines = []
    report = fit_from_bags([bag], out, FitConfig(epochs=2, batch_size=16), start=load_checkpoint(start),
                           env="keep", log=lines.append)
    assert sorted(report["opponents"]) == TRAIN_LABELS
    assert sum(b["episodes"] for b in report["bags"]) == 24 and not report["skipped"]
    check_d2(np.asarray(report["d2"]["matrix"]))
    assert len(report["correlations"]) == 3
    assert any("rank correlation of embedding distances with d2" in line for line in lines)
    learner, meta = load_learner(out, "keep")
    assert learner.phi is not None and meta["env"] == "keep" and meta["fit"]["epochs"] == 2


def test_football_fits_offline_too(tmp_path):
    """Discrete joint actions of other sizes and a PPO learner (Football: 12 goalkeeper x 11 shooter
    actions, GRU phi): synthetic episodes, no gfootball."""
    from mpr_ros.envs import football

    spec = env_spec("football")
    assert fit_labels("football", "train", ()) == ["pi_0", "pi_1", "pi_2"]
    rng = np.random.default_rng(0)
    horizon, obs_dim = 20, len(spec.obs_labels)
    episodes = []
    for k, label in enumerate(["pi_0", "pi_1", "pi_2"]):
        for i in range(8):  # each shooter prefers its own actions
            shooter = rng.choice(11, horizon, p=np.roll(np.r_[0.5, np.full(10, 0.05)], 3 * k))
            episodes.append(Episode(rng.standard_normal((horizon + 1, obs_dim)).astype(np.float32),
                                    rng.integers(0, 12, horizon), shooter, label, len(episodes)))
    torch.manual_seed(0)
    config = PPOConfig()
    learner = PPO(obs_dim, 12, 11, None, get_method("ppo+mpr-nors"), config)
    start = tmp_path / "gk.safetensors"
    save_checkpoint(start, learner.state_dict(), {
        "env": "football", "method": "ppo+mpr-nors", "seed": 0, "ppo": config.to_dict(),
        "obs_labels": list(spec.obs_labels), "action_labels": list(football.GOALKEEPER_ACTION_LABELS),
        "action_bound": None, "opponents": ["pi_0", "pi_1", "pi_2"], "d2": np.zeros((3, 3)).tolist(),
        "reference_representations": np.zeros((3, 32)).tolist(), "pool": "somewhere"})
    result = fit(episodes, FitConfig(epochs=1), start=start, spec=spec)
    assert result.tables.shape == (3, 12, 11) and isinstance(result.phi, PhiGRU)
    assert np.allclose(result.d2, result.d2.T) and np.all(result.d2[~np.eye(3, dtype=bool)] > 0)
    out = write_checkpoint(tmp_path / "phi.safetensors", result, env="football", obs_labels=spec.obs_labels)
    _, meta = load_learner(out, "football")
    assert meta["pool"] == "somewhere" and meta["action_bound"] is None
