"""phi and its losses: shapes, step-by-step equals whole-sequence, and each loss does its job."""
import numpy as np
import pytest
import torch

from mpr_ros.encoder import Phi
from mpr_ros.representation import (action_prediction_loss, in_batch_triplets, l2_distance, metric_loss,
                                    triplet_loss)


def test_phi_is_the_papers_network():
    phi = Phi(6)
    assert phi.lstm.num_layers == 2 and phi.lstm.hidden_size == 128
    z, (h, c) = phi(torch.zeros(3, 7, 6))
    assert z.shape == (3, 7, 32) and h.shape == (2, 3, 128)


def test_step_by_step_equals_whole_sequence():
    torch.manual_seed(0)
    phi = Phi(6)
    obs = torch.randn(4, 9, 6)
    whole, _ = phi(obs)
    state, steps = None, []
    for t in range(9):
        z, state = phi.step(obs[:, t], state)
        steps.append(z)
    torch.testing.assert_close(torch.stack(steps, 1), whole, rtol=1e-5, atol=1e-6)


def test_metric_loss_is_zero_when_distances_match_and_has_finite_gradient_at_zero():
    z_i = torch.zeros(2, 3, 4)
    z_j = torch.zeros(2, 3, 4)
    z_j[1, :, 0] = 2.0
    loss = metric_loss(z_i, z_j, torch.tensor([0.0, 2.0]))
    assert float(loss) == pytest.approx(0.0, abs=1e-6)
    z = torch.zeros(1, 1, 4, requires_grad=True)
    metric_loss(z, z.detach(), torch.tensor([1.0])).backward()
    assert torch.isfinite(z.grad).all()


def test_metric_loss_fits_phi_to_d2():
    """Training phi on the MPR loss makes representation distances follow d2."""
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    d2 = torch.tensor([[0.0, 1.0, 3.0], [1.0, 0.0, 2.0], [3.0, 2.0, 0.0]])
    means = torch.tensor([[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0]])
    phi = Phi(4, hidden_size=32, embedding_dim=8)
    opt = torch.optim.Adam(phi.parameters(), lr=3e-3)
    for _ in range(300):
        labels = torch.as_tensor(rng.integers(0, 3, 32))
        obs = means[labels].unsqueeze(1) + 0.1 * torch.randn(32, 5, 4)
        z, _ = phi(obs)
        partner = torch.roll(torch.arange(32), 1)
        loss = metric_loss(z, z[partner], d2[labels, labels[partner]])
        opt.zero_grad()
        loss.backward()
        opt.step()
    z, _ = phi(means.unsqueeze(1).repeat(1, 5, 1))
    last = z[:, -1]
    got = l2_distance(last.unsqueeze(0), last.unsqueeze(1))
    off = ~torch.eye(3, dtype=torch.bool)
    torch.testing.assert_close(got[off], d2[off], atol=0.25, rtol=0.0)


def test_in_batch_triplets_pick_same_and_other_opponents():
    rng = np.random.default_rng(0)
    labels = np.array([0, 0, 1, 1, 2])  # the lone 2 has no positive: it anchors nothing
    a, p, n = in_batch_triplets(labels, rng)
    assert set(a) == {0, 1, 2, 3}
    assert np.all(labels[a] == labels[p]) and np.all(a != p) and np.all(labels[a] != labels[n])
    assert in_batch_triplets(np.zeros(4, int), rng)[0].size == 0


def test_triplet_loss_and_action_prediction_loss_behave():
    anchor = torch.zeros(2, 3, 4)
    near = anchor + 0.01
    far = anchor + 5.0
    assert float(triplet_loss(anchor, near, far, margin=1.0)) == 0.0
    assert float(triplet_loss(anchor, far, near, margin=1.0)) > 1.0
    logits = torch.full((2, 3, 5), -10.0)
    logits[..., 2] = 10.0
    assert float(action_prediction_loss(logits, torch.full((2, 3), 2))) < 1e-6
    with pytest.raises(RuntimeError, match="no action head"):
        Phi(6).predict_opponent_action(torch.zeros(1, 32))


def test_numpy_stepper_follows_torch_phi():
    from mpr_ros.encoder import PhiStepper
    torch.manual_seed(3)
    phi = Phi(6)
    obs = torch.randn(1, 150, 6) * 2
    with torch.no_grad():
        whole, _ = phi(obs)
    stepper, state = PhiStepper(phi), None
    for t in range(150):
        z, state = stepper.step(obs[0, t].numpy(), state)
        np.testing.assert_allclose(z, whole[0, t].numpy(), rtol=1e-4, atol=1e-5)
    assert z.dtype == np.float32
