"""The DQN's numpy face (QStepper, Actor) against the torch networks it is made from; how z joins."""
import numpy as np
import pytest
import torch

from mpr_ros.learners.dqn import DQN, Actor, DQNConfig, QStepper
from mpr_ros.methods import get_method
from mpr_ros.study import build_parser, config_from_args


def test_qstepper_follows_torch_q_with_and_without_representation():
    torch.manual_seed(5)
    rng = np.random.default_rng(5)
    for method, z_input in (("dqn", "raw"), ("dqn+mpr-nors", "raw"), ("dqn+mpr-nors", "layernorm")):
        learner = DQN(6, 5, 5, get_method(method), DQNConfig(z_input=z_input))
        stepper = QStepper(learner.q)
        obs = rng.normal(size=(200, 6)).astype(np.float32) * 2
        z = rng.normal(size=(200, 32)).astype(np.float32) if learner.phi is not None else None
        with torch.no_grad():
            want = learner.q(torch.as_tensor(obs), None if z is None else torch.as_tensor(z)).numpy()
        got = np.stack([stepper.values(obs[i], None if z is None else z[i]) for i in range(200)])
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
        assert got.dtype == np.float32


def test_actor_chooses_what_dqn_act_chooses_from_the_same_seed():
    torch.manual_seed(6)
    learner = DQN(6, 5, 5, get_method("dqn+mpr-nors"))
    actor = Actor(learner)
    rng = np.random.default_rng(6)
    obs = rng.normal(size=(300, 6)).astype(np.float32)
    z = rng.normal(size=(300, 32)).astype(np.float32)
    for epsilon in (0.0, 0.3, 1.0):
        ours, theirs = np.random.default_rng(7), np.random.default_rng(7)
        a = [actor.act(obs[i], z[i], epsilon, ours) for i in range(300)]
        b = [int(learner.act(obs[i:i + 1], torch.as_tensor(z[i:i + 1]), epsilon, theirs)[0])
             for i in range(300)]
        assert a == b
    assert len(set(a)) > 1  # epsilon = 1: uniformly random actions, not one constant


def test_layernorm_input_makes_q_blind_to_the_scale_of_z():
    torch.manual_seed(2)
    learner = DQN(6, 5, 5, get_method("dqn+mpr-nors"), DQNConfig(z_input="layernorm"))
    obs, z = torch.randn(20, 6), torch.randn(20, 32)
    with torch.no_grad():
        np.testing.assert_allclose(learner.q(obs, z).numpy(), learner.q(obs, 7 * z + 3).numpy(), atol=1e-4)
        raw = DQN(6, 5, 5, get_method("dqn+mpr-nors"))
        assert not torch.allclose(raw.q(obs, z), raw.q(obs, 7 * z + 3), atol=1e-4)
    assert not learner.q.state_dict().keys() - raw.q.state_dict().keys()  # no learned affine: same weights
    plain = DQN(6, 5, 5, get_method("dqn+oracle"), DQNConfig(z_input="layernorm"), told_dim=1)
    assert plain.q.z_input == "raw"  # a told d is 1-d, which a LayerNorm would make 0: methods without phi
    #                                  take their input as it is


def test_z_input_is_stored_flat_and_old_configs_are_raw():
    assert DQNConfig().z_input == "raw" and DQNConfig(z_input="layernorm").to_dict()["z_input"] == "layernorm"
    old = DQNConfig().to_dict()
    del old["z_input"]
    assert DQNConfig.from_dict(old) == DQNConfig()
    assert DQNConfig.from_dict(DQNConfig(z_input="layernorm").to_dict()).z_input == "layernorm"
    with pytest.raises(ValueError, match="z_input"):
        DQNConfig(z_input="scaled")


def test_study_command_line_sets_z_input_on_push_and_refuses_it_on_ppo_envs(tmp_path):
    parse = build_parser().parse_args
    assert config_from_args(parse(["--out", str(tmp_path)])).dqn.z_input == "raw"
    cfg = config_from_args(parse(["--out", str(tmp_path), "--z-input", "layernorm"]))
    assert cfg.dqn.z_input == "layernorm" and cfg.dqn.learning_rate == DQNConfig().learning_rate
    for env in ("keep", "football"):
        with pytest.raises(ValueError, match="--z-input is for the DQN envs"):
            config_from_args(parse(["--out", str(tmp_path), "--env", env, "--z-input", "layernorm"]))
