"""The Gymnasium environment ``hybridlane/LaneChange-v0``: one ego on the paper's two-lane road.

Observation: the 24 values of Eq. 1-2 and 6 (``hybridlane.sim.observation`` lists
their order and units). Action: ``(k, (a_x, a_y))`` with ``k`` in {0 left, 1 keep,
2 right} and **a_x lateral**, **a_y longitudinal** (m/s^2). Parameters outside
the range that ``k`` allows (Table 1) are projected into it and ``info`` says so.

``info`` keys:

- ``time`` (s), ``ideal_lane`` (n_0*, Eq. 7), ``neighbours`` ({"V1".."V4": vehicle index or -1});
- ``reward_terms``: R1..R5 unweighted, summed over the decision's physics steps, under
  ``safety_vehicles``, ``safety_boundary``, ``car_following``, ``lane_keeping``, ``lane_changing``,
  and ``comfort`` (ours, -(a_x^2 + a_y^2) of the ego; weight ``reward.weights.comfort``: 0 in ``paper``, 0.3 in ``default``);
- ``terminal_penalty`` (``reward.terminal_penalty`` on a failure, ``reward.section_end_penalty`` x dp_c at the
  section's end) and ``reward_total`` (weighted total of Eq. 19 plus penalty, raw units);
- ``collision``, ``boundary_exit``, ``end_of_section``, ``time_limit`` (bools);
- ``action_projected`` (bool) and ``applied_action`` ((a_x, a_y) after projection and, with
  ``dynamics.shield_inverse_ttc`` > 0, the safety filter of sim/shield.py); with the filter on,
  ``action_shielded`` (bool: the filter changed the action);
- ``vehicles``: the raw state of every vehicle at every physics step of this decision:
  ``t`` [n], and ``x``, ``y``, ``vx``, ``vy``, ``ax``, ``ay``, ``lane`` [n, N] (vehicle 0 is the ego).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from hybridlane.config import Config, load_config
from hybridlane.envs.render import render_frame
from hybridlane.envs.spaces import action_space, observation_space
from hybridlane.sim import Simulation
from hybridlane.sim.actions import NUM_DECISIONS, validate_action
from hybridlane.sim.neighbours import ROLE_NAMES
from hybridlane.sim.rewards import TERM_NAMES
from hybridlane.sim.scenarios import get_scenario
from hybridlane.sim.seeding import episode_uniforms

ConfigLike = Config | Mapping[str, Any] | str | Path | None


class LaneChangeEnv(gym.Env):
    """One of the paper's four scenarios as a Gymnasium environment.

    Args:
        scenario: 1..4 (Table 3, Sec. 4.1).
        config: a ``Config``, a mapping, or a TOML path; None is the ``default`` preset.
        preset: ``"paper"`` or ``"default"``, the base for ``config`` (overrides its own).
        render_mode: None or ``"rgb_array"``.
        backend: the simulation's, ``"auto"`` (the compiled kernel of sim/fused.py where numba
            imports), ``"numba"`` or ``"numpy"`` (the reference kernels); bit-identical results.

    ``reset(options={"perturb": True})`` starts from a perturbed initial state
    (``config.traffic``); ``traffic.perturb_on_reset`` makes that the default.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, scenario: int = 1, config: ConfigLike = None, preset: str | None = None,
                 render_mode: str | None = None, backend: str = "auto"):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.cfg = load_config(config, preset)
        self.scenario = get_scenario(scenario)
        self.render_mode = render_mode
        self.observation_space = observation_space(self.cfg)
        self.action_space = action_space(self.cfg)
        decision_time = self.cfg.dynamics.dt * self.cfg.dynamics.decision_steps
        self.metadata = {**self.metadata, "render_fps": max(1, round(1.0 / decision_time))}
        self.sim = Simulation(self.cfg, self.scenario, num_envs=1, backend=backend)
        self._ideal_lane = 1
        self._seed: int | None = None  # counter-based seeding (sim/seeding.py): episode = resets since seeding
        self._episode = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = options or {}
        perturb = bool(options.get("perturb", self.cfg.traffic.perturb_on_reset))
        if seed is not None:
            if seed < 0:
                raise ValueError(f"seed must be non-negative, got {seed}")
            self._seed, self._episode = int(seed), 0
        elif self._seed is None:  # never seeded: Gymnasium's entropy-seeded np_random picks one
            self._seed, self._episode = int(self.np_random.integers(2**62)), 0
        else:
            self._episode += 1
        uniforms = episode_uniforms(self._seed, self._episode, self.sim.noise_size)
        obs = self.sim.reset(uniforms, perturb)
        s = self.sim.state
        self._ideal_lane = int(self.sim.ideal_lanes[0])
        info = {
            "time": 0.0,
            "ideal_lane": self._ideal_lane,
            "perturbed": perturb,
            "neighbours": dict(zip(ROLE_NAMES, self.sim.roles[0].tolist())),
            "vehicles": {"t": s.t.copy(), "x": s.x.copy(), "y": s.y.copy(), "vx": s.vx.copy(), "vy": s.vy.copy(),
                         "ax": s.ax.copy(), "ay": s.ay.copy(), "lane": self.sim.lanes.copy(),
                         "ideal_lane": self.sim.ideal_lanes.copy()},
        }
        return obs[0], info

    def step(self, action):
        k, params = action
        k = np.array([k], dtype=np.int64).reshape(1)
        params = np.array(params, dtype=np.float64).reshape(1, 2)
        if not (0 <= k[0] < NUM_DECISIONS and math.isfinite(params[0, 0]) and math.isfinite(params[0, 1])):
            validate_action(k, params)  # raises with the message
        r = self.sim.step(k, params, record=True)
        self._ideal_lane = r.ideal_lane.item()  # .item(): one call per Python scalar, no indexing
        info = {
            "time": self.sim.state.t.item(),
            "ideal_lane": self._ideal_lane,
            "neighbours": dict(zip(ROLE_NAMES, r.roles[0].tolist())),
            "reward_terms": dict(zip(TERM_NAMES, r.terms[0].tolist())),
            "terminal_penalty": r.penalty.item(),
            "reward_total": r.total.item(),
            "collision": r.collision.item(),
            "boundary_exit": r.boundary_exit.item(),
            "end_of_section": r.end_of_section.item(),
            "time_limit": r.time_limit.item(),
            "action_projected": r.projected.item(),
            "applied_action": r.applied[0],
            **({} if r.shielded is None else {"action_shielded": r.shielded.item()}),
            "vehicles": {key: v[:, 0] for key, v in r.trajectory.items()},
        }
        return r.obs[0], r.reward.item(), r.terminated.item(), r.truncated.item(), info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        s = self.sim.state
        return render_frame(s.x[0], s.y[0], self.cfg, self._ideal_lane)
