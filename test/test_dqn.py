"""The DQN's numpy face (QStepper, Actor) against the torch networks it is made from."""
import numpy as np
import torch

from mpr_ros.learners.dqn import DQN, Actor, QStepper
from mpr_ros.methods import get_method


def test_qstepper_follows_torch_q_with_and_without_representation():
    torch.manual_seed(5)
    rng = np.random.default_rng(5)
    for method in ("dqn", "dqn+mpr-nors"):
        learner = DQN(6, 5, 5, get_method(method))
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
