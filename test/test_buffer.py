"""The episode buffer: ring order, overwrite of the oldest, shape checks."""
import numpy as np
import pytest

from mpr_ros.buffer import EpisodeBatch, EpisodeBuffer


def episodes(first_label, n, horizon=3, obs_dim=2):
    labels = np.arange(first_label, first_label + n)
    obs = np.repeat(labels[:, None, None], horizon + 1, 1).repeat(obs_dim, 2).astype(np.float32)
    zeros = np.zeros((n, horizon), np.int64)
    return EpisodeBatch(obs, zeros, zeros, zeros.astype(np.float32), labels)


def test_ring_buffer_overwrites_the_oldest_and_reports_age_order():
    buf = EpisodeBuffer(capacity=4, episode_length=3, obs_dim=2)
    buf.add(episodes(0, 3))
    assert buf.size == 3 and list(buf.labels[buf.recent_indices()]) == [0, 1, 2]
    buf.add(episodes(3, 3))
    assert buf.size == 4 and list(buf.labels[buf.recent_indices()]) == [2, 3, 4, 5]
    got = buf.get(buf.recent_indices())
    assert np.all(got.obs[:, 0, 0] == got.labels)


def test_sampling_and_bad_shapes():
    buf = EpisodeBuffer(capacity=4, episode_length=3, obs_dim=2)
    with pytest.raises(ValueError, match="empty"):
        buf.sample_indices(2, np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"shape \(B, 4, 2\)"):
        buf.add(episodes(0, 2, horizon=5))
    with pytest.raises(ValueError, match="capacity 4"):
        buf.add(episodes(0, 5))
    buf.add(episodes(0, 2))
    assert set(buf.sample_indices(50, np.random.default_rng(0))) == {0, 1}
