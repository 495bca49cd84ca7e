"""A uniform replay buffer in NumPy (Algorithm 1, lines 8-9), ring-shaped, checkpointable.

A row is one decision step: ``(s, k, x, r, s', terminated)`` where ``x`` holds the
parameters of every k [3, 2] (the P-DQN critic sees all of them), ``r`` is the
training reward (scaled, Sec. 3) and ``terminated`` says not to bootstrap (a
truncated step is stored with ``terminated = 0`` and its true last observation as s').
With ``cost_dim`` > 0 a row also holds ``costs``: the unweighted sums of the reward terms whose
weights training adapts (``train.comfort_target``), so a batch can be priced at the current weights.
With ``demonstrations`` a row also holds ``demo``: 1 for a demonstrator's transition
(``train.baseline_share``), 0 for the networks' (``agent.demonstration_weight`` clones the former).
Sampling takes an explicit ``numpy.random.Generator`` so that a run's batches are a
pure function of its seed and update counter (exact resume).
"""

from __future__ import annotations

import numpy as np


class ReplayBuffer:
    def __init__(self, capacity: int, obs_dim: int = 24, num_decisions: int = 3, param_dim: int = 2,
                 cost_dim: int = 0, demonstrations: bool = False):
        if capacity < 1:
            raise ValueError(f"replay capacity must be at least 1, got {capacity}")
        self.capacity = capacity
        self.data = {
            "obs": np.zeros((capacity, obs_dim), np.float32),
            "k": np.zeros(capacity, np.int32),
            "params": np.zeros((capacity, num_decisions, param_dim), np.float32),
            "reward": np.zeros(capacity, np.float32),
            "next_obs": np.zeros((capacity, obs_dim), np.float32),
            "terminated": np.zeros(capacity, np.float32),
        }
        if cost_dim:
            self.data["costs"] = np.zeros((capacity, cost_dim), np.float32)
        if demonstrations:
            self.data["demo"] = np.zeros(capacity, np.float32)
        self.pos = 0  # next row to write
        self.size = 0  # rows filled

    def __len__(self) -> int:
        return self.size

    def add(self, **rows: np.ndarray) -> None:
        """Append a batch of rows (every field, same leading length n); the oldest are overwritten."""
        if set(rows) != set(self.data):
            raise ValueError(f"replay rows need exactly the fields {tuple(self.data)}, got {tuple(rows)}")
        n = len(rows["k"])
        if n == 0:
            return
        if n > self.capacity:  # keep only the newest rows
            rows = {key: v[-self.capacity:] for key, v in rows.items()}
            n = self.capacity
        idx = (self.pos + np.arange(n)) % self.capacity
        for key, value in rows.items():
            self.data[key][idx] = value
        self.pos = int((self.pos + n) % self.capacity)
        self.size = int(min(self.size + n, self.capacity))

    def sample(self, rng: np.random.Generator, batch_size: int, num_batches: int = 1) -> dict[str, np.ndarray]:
        """``num_batches`` minibatches drawn uniformly with replacement: arrays [num_batches, batch_size, ...]."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        idx = rng.integers(0, self.size, size=(num_batches, batch_size))
        return {key: value[idx] for key, value in self.data.items()}

    def state_dict(self) -> dict:
        """The filled rows and the write position (for a checkpoint)."""
        return {"capacity": self.capacity, "pos": self.pos, "size": self.size,
                **{key: value[: self.size].copy() for key, value in self.data.items()}}

    def load_state_dict(self, state: dict) -> None:
        if int(state["capacity"]) != self.capacity:
            raise ValueError(f"replay capacity {int(state['capacity'])} in the checkpoint, {self.capacity} configured")
        size = int(state["size"])
        for key in self.data:
            if key not in state:
                raise ValueError(f"replay field {key!r} is missing")
            value = np.asarray(state[key])
            if value.shape != (size,) + self.data[key].shape[1:]:
                raise ValueError(f"replay field {key!r} has shape {value.shape}, expected {(size,) + self.data[key].shape[1:]}")
            self.data[key][:size] = value
            self.data[key][size:] = 0
        self.pos, self.size = int(state["pos"]), size
