"""A native batched ``gymnasium.vector.VectorEnv`` over the same simulation core.

All environments step in one call on [E, N] arrays (no loop over environments).
Autoreset is same-step: when an environment ends, the returned observation is
already the first of its next episode, and ``info["final_obs"]`` (rows marked by
``info["_final_obs"]``) holds the last observation of the one that ended.

Seeding is per environment: ``reset(seed=s)`` gives environment ``i`` the seed
``s + i`` (or pass a list of seeds). Every reset of environment ``i`` draws its
perturbation and profile from a counter-based generator keyed by (seed_i, episode_i),
so an environment's episodes do not depend on how many environments run beside it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from hybridlane.config import load_config
from hybridlane.envs.lane_change import ConfigLike
from hybridlane.envs.spaces import action_space, observation_space
from hybridlane.sim import Simulation
from hybridlane.sim.actions import validate_action
from hybridlane.sim.rewards import TERM_NAMES
from hybridlane.sim.scenarios import get_scenario
from hybridlane.sim.seeding import counter_uniforms

class LaneChangeVectorEnv(VectorEnv):
    """``num_envs`` copies of one scenario in one batched simulation.

    ``backend`` is the simulation's (see ``LaneChangeEnv``): ``"auto"``, ``"numba"`` or ``"numpy"``.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 1, scenario: int = 1, config: ConfigLike = None, preset: str | None = None,
                 backend: str = "auto"):
        if num_envs < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}")
        self.cfg = load_config(config, preset)
        self.num_envs = num_envs
        self.sim = Simulation(self.cfg, get_scenario(scenario), num_envs, backend=backend)
        self.single_observation_space = observation_space(self.cfg)
        self.single_action_space = action_space(self.cfg)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._seeds = np.arange(num_envs, dtype=np.uint64)
        self._episodes = np.zeros(num_envs, dtype=np.uint64)
        self._perturb = np.full(num_envs, self.cfg.traffic.perturb_on_reset)
        self.episode_returns = np.zeros(num_envs)  # raw weighted return of the running episodes
        self.episode_lengths = np.zeros(num_envs, np.int64)

    def reset(self, *, seed: int | Sequence[int] | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            seeds = np.asarray([seed + i for i in range(self.num_envs)] if np.isscalar(seed) else seed)
            if seeds.shape != (self.num_envs,):
                raise ValueError(f"expected {self.num_envs} seeds, got {seeds.size}")
            if np.any(seeds < 0):
                raise ValueError("seeds must be non-negative")
            self._seeds = seeds.astype(np.uint64)
            self._episodes[:] = 0
        options = options or {}
        self._perturb = np.broadcast_to(np.asarray(options.get("perturb", self._perturb), bool), (self.num_envs,)).copy()
        obs = self.sim.reset(counter_uniforms(self._seeds, self._episodes, self.sim.noise_size), self._perturb)
        self._episodes += np.uint64(1)
        self.episode_returns[:] = 0.0
        self.episode_lengths[:] = 0
        return obs, {"ideal_lane": self.sim.ideal_lanes.copy()}

    def step(self, actions):
        k, params = actions
        k = np.asarray(k, dtype=np.int64).reshape(self.num_envs)
        params = np.asarray(params, dtype=np.float64).reshape(self.num_envs, 2)
        validate_action(k, params)
        r = self.sim.step(k, params)
        self.episode_returns += r.total
        self.episode_lengths += 1
        info: dict[str, Any] = {
            "reward_terms": dict(zip(TERM_NAMES, r.terms.T)),
            "terminal_penalty": r.penalty,
            "reward_total": r.total,
            "ideal_lane": r.ideal_lane,
            "collision": r.collision,
            "boundary_exit": r.boundary_exit,
            "end_of_section": r.end_of_section,
            "time_limit": r.time_limit,
            "action_projected": r.projected,
        }
        if r.shielded is not None:
            info["action_shielded"] = r.shielded
        done = r.terminated | r.truncated
        obs = r.obs
        if done.any():
            info["final_obs"] = obs
            info["_final_obs"] = done
            info["episode_return"] = np.where(done, self.episode_returns, 0.0)
            info["episode_length"] = np.where(done, self.episode_lengths, 0)
            uniforms = counter_uniforms(self._seeds[done], self._episodes[done], self.sim.noise_size)
            obs = self.sim.reset(uniforms, self._perturb[done], mask=done)
            self._episodes += done.astype(np.uint64)
            self.episode_returns[done] = 0.0
            self.episode_lengths[done] = 0
        return obs, r.reward, r.terminated, r.truncated, info
