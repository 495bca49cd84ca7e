"""The replay buffer: ring overwrite, uniform sampling, reproducible batches, checkpoint round trip."""

from __future__ import annotations

import numpy as np
import pytest

from hybridlane.agents.replay import ReplayBuffer


def rows(start: int, n: int) -> dict:
    i = np.arange(start, start + n)
    return {
        "obs": np.repeat(i[:, None], 24, 1).astype(np.float32),
        "k": (i % 3).astype(np.int32),
        "params": np.repeat(i[:, None, None], 3, 1).repeat(2, 2).astype(np.float32),
        "reward": i.astype(np.float32),
        "next_obs": np.repeat(i[:, None] + 1, 24, 1).astype(np.float32),
        "terminated": (i % 2).astype(np.float32),
    }


def test_ring_overwrites_oldest():
    buf = ReplayBuffer(5)
    buf.add(**rows(0, 3))
    assert len(buf) == 3 and buf.pos == 3
    buf.add(**rows(3, 4))  # 0..6 into 5 slots: 0 and 1 are gone
    assert len(buf) == 5 and buf.pos == 2
    assert sorted(buf.data["reward"].tolist()) == [2, 3, 4, 5, 6]


def test_batch_larger_than_capacity_keeps_newest():
    buf = ReplayBuffer(4)
    buf.add(**rows(0, 10))
    assert sorted(buf.data["reward"].tolist()) == [6, 7, 8, 9]


def test_rows_stay_aligned_and_sampling_is_uniform():
    buf = ReplayBuffer(100)
    buf.add(**rows(0, 10))
    batch = buf.sample(np.random.default_rng(0), 64, 50)
    assert batch["obs"].shape == (50, 64, 24) and batch["params"].shape == (50, 64, 3, 2)
    r = batch["reward"]
    np.testing.assert_array_equal(batch["obs"][..., 0], r)  # fields of one row travel together
    np.testing.assert_array_equal(batch["next_obs"][..., 5], r + 1)
    np.testing.assert_array_equal(batch["k"], r.astype(int) % 3)
    assert r.max() <= 9  # only filled rows
    counts = np.bincount(r.astype(int).ravel(), minlength=10) / r.size
    np.testing.assert_allclose(counts, 0.1, atol=0.02)


def test_same_generator_same_batches():
    buf = ReplayBuffer(50)
    buf.add(**rows(0, 50))
    a = buf.sample(np.random.default_rng([1, 2, 3]), 8, 2)
    b = buf.sample(np.random.default_rng([1, 2, 3]), 8, 2)
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])


def test_state_dict_round_trip():
    buf = ReplayBuffer(8)
    buf.add(**rows(0, 11))
    other = ReplayBuffer(8)
    other.load_state_dict(buf.state_dict())
    assert (other.pos, other.size) == (buf.pos, buf.size)
    for key in buf.data:
        np.testing.assert_array_equal(other.data[key], buf.data[key])
    other.add(**rows(11, 1))
    buf.add(**rows(11, 1))
    np.testing.assert_array_equal(other.data["reward"], buf.data["reward"])


def test_errors():
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(0)
    buf = ReplayBuffer(4)
    with pytest.raises(ValueError, match="empty"):
        buf.sample(np.random.default_rng(0), 2)
    with pytest.raises(ValueError, match="fields"):
        buf.add(obs=np.zeros((1, 24)))
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(5).load_state_dict(buf.state_dict())


def test_costs_ride_with_their_rows_and_round_trip():
    buf = ReplayBuffer(6, cost_dim=2)
    r = rows(0, 9)
    buf.add(**r, costs=np.stack([-r["reward"], -2 * r["reward"]], 1))  # 0..8 into 6 slots
    batch = buf.sample(np.random.default_rng(1), 32)
    np.testing.assert_array_equal(batch["costs"], np.stack([-batch["reward"], -2 * batch["reward"]], -1))
    other = ReplayBuffer(6, cost_dim=2)
    other.load_state_dict(buf.state_dict())
    np.testing.assert_array_equal(other.data["costs"], buf.data["costs"])
    with pytest.raises(ValueError, match="fields"):
        buf.add(**rows(9, 1))  # a buffer with costs needs them on every row
    with pytest.raises(ValueError, match="'costs' is missing"):
        ReplayBuffer(8, cost_dim=2).load_state_dict(ReplayBuffer(8).state_dict())
