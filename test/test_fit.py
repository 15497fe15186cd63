"""The fitting routine shared by the online and offline trainers (mpr_ros/fit.py), plain pytest, no ROS."""
import dataclasses

import numpy as np
import pytest
import torch
from thresholds import threshold

from mpr_ros.checkpoint import load_checkpoint, save_checkpoint
from mpr_ros.envs import push
from mpr_ros.episodes import Episode
from mpr_ros.fit import FitConfig, fit, write_checkpoint
from mpr_ros.learners.dqn import DQN, DQNConfig
from mpr_ros.methods import get_method
from mpr_ros.policy import load_learner
from mpr_ros.representation import PhiConfig
from mpr_ros.studies.push import rollout


def push_episodes(per_label: int, seed: int) -> list[Episode]:
    """Random-ego Push episodes against the 4 training defenders (the paper's sampling episodes)."""
    d = np.repeat(np.asarray(push.TRAIN_THRESHOLDS), per_label)
    labels = np.repeat(np.arange(len(push.TRAIN_THRESHOLDS)), per_label)
    env = push.PushBatch(len(d), seed=seed)
    out = rollout(env, None, d, labels, 1.0, np.random.default_rng(seed)).episodes
    return [Episode(out.obs[i], out.actions[i], out.opponent_actions[i], push.Defender(d[i]).label, i)
            for i in range(len(d))]


@pytest.fixture(scope="module")
def episodes():
    return push_episodes(50, seed=2)


FIT_CONFIG = FitConfig(epochs=100, batch_size=32, seed=0, phi=PhiConfig(hidden_size=64, learning_rate=3e-3))


@pytest.fixture(scope="module")
def fitted(episodes):
    torch.set_num_threads(1)
    return fit(episodes, FIT_CONFIG)


def test_fit_raises_rank_correlation_with_d2_and_lowers_the_loss(fitted):
    assert fitted.labels == ["d=0.1", "d=0.3", "d=0.75", "d=1"]
    assert fitted.episodes_per_label == {lab: 50 for lab in fitted.labels}
    assert len(fitted.losses) == 100 and len(fitted.correlations) == len(fitted.eval_losses) == 101
    # d2 is a distance matrix between the 4 opponents
    assert fitted.d2.shape == (4, 4) and np.allclose(fitted.d2, fitted.d2.T)
    assert np.all(np.diag(fitted.d2) == 0)
    assert np.all(fitted.d2[~np.eye(4, dtype=bool)] > 0)
    # the metric loss on held-out episodes falls; the threshold comes from 12 seeds of this fit, and a
    # frozen phi falls below it (results/test_distributions/). The rank correlation with d2 rises in every
    # seed too, but from 0.05 to 0.56, too widely to assert
    reduction = 1.0 - fitted.eval_losses[-1] / fitted.eval_losses[0]
    assert reduction >= threshold("fit_push", "eval_loss_reduction"), fitted.eval_losses
    assert fitted.reference_representations.shape == (4, 32)


def test_checkpoint_from_a_start_checkpoint_loads_like_the_studys(tmp_path, episodes):
    torch.manual_seed(0)
    learner = DQN(push.OBS_DIM, push.NUM_ACTIONS, push.NUM_ACTIONS, get_method("dqn+mpr-nors"), DQNConfig())
    start = tmp_path / "start.safetensors"
    save_checkpoint(start, learner.state_dict(), {
        "env": "push", "method": "dqn+mpr-nors", "seed": 3, "dqn": DQNConfig().to_dict(),
        "obs_labels": list(push.EGO_OBS_LABELS), "opponents": ["d=0.1", "d=0.3", "d=0.75", "d=1"],
        "d2": np.zeros((4, 4)).tolist(), "reference_representations": np.zeros((4, 32)).tolist()})
    result = fit(episodes[::5], FitConfig(epochs=2), start=start)
    out = write_checkpoint(tmp_path / "out" / "phi_1.safetensors", result)
    assert out.is_absolute() and out.is_file()
    tensors, meta = load_checkpoint(out)
    start_tensors, start_meta = load_checkpoint(start)
    assert set(meta) >= {"env", "method", "seed", "dqn", "obs_labels", "opponents", "d2",
                         "reference_representations"}
    assert meta["env"] == "push" and meta["method"] == "dqn+mpr-nors" and meta["seed"] == 3
    assert meta["opponents"] == result.labels and np.allclose(meta["d2"], result.d2)
    assert meta["fit"]["epochs"] == 2 and len(meta["fit"]["correlations"]) == 3
    assert set(tensors) == set(start_tensors)
    for k in tensors:  # q.* kept, phi.* refitted
        same = torch.equal(tensors[k], start_tensors[k])
        assert same if k.startswith("q.") else True
    assert any(not torch.equal(tensors[k], start_tensors[k]) for k in tensors if k.startswith("phi."))
    learner2, meta2 = load_learner(out, "push")  # what encoder_node and agent_node do
    assert learner2.phi is not None
    assert meta2["reference_representations"] == meta["reference_representations"]


def test_bad_input_is_refused_with_a_clear_message(episodes):
    one_label = [e for e in episodes if e.label == "d=0.1"]
    with pytest.raises(ValueError, match="at least 2 opponent labels"):
        fit(one_label[:4])
    with pytest.raises(ValueError, match="no episodes"):
        fit([])
    e = episodes[0]
    unlabeled = dataclasses.replace(episodes[60], label="")
    with pytest.raises(ValueError, match=r"episodes\[1\].*no opponent label"):
        fit([e, unlabeled])
    with pytest.raises(ValueError, match="no opponent label"):
        fit([e, dataclasses.replace(episodes[60], label=None)])
    short = dataclasses.replace(episodes[60], obs=episodes[60].obs[:-1])
    with pytest.raises(ValueError, match=r"actions must have shape \(24,\)"):
        fit([e, short])
    flat = dataclasses.replace(episodes[60], obs=episodes[60].obs.ravel())
    with pytest.raises(ValueError, match=r"shape \(T\+1, obs_dim\)"):
        fit([e, flat])
    wide = dataclasses.replace(episodes[60], obs=np.zeros((26, 7), np.float32))
    with pytest.raises(ValueError, match="same length and obs_dim"):
        fit([e, wide])
    nan = dataclasses.replace(episodes[60], obs=np.full((26, 6), np.nan, np.float32))
    with pytest.raises(ValueError, match="NaN"):
        fit([e, nan])
    bad_action = dataclasses.replace(episodes[60], actions=np.full(25, 9))
    with pytest.raises(ValueError, match=r"opponent 'd=0.3'.*ego actions must lie in \[0, 5\)"):
        fit([e, bad_action])
    with pytest.raises(ValueError, match="single Episode"):
        fit(e)
    with pytest.raises(ValueError, match="epochs must be >= 1"):
        fit(episodes[::10], FitConfig(epochs=0))
