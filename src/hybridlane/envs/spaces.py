"""Observation and action spaces shared by the single and the vector environment."""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from hybridlane.config import Config
from hybridlane.sim.actions import NUM_DECISIONS
from hybridlane.sim.observation import extra_bounds, extra_names, observation_scale


def observation_bounds(cfg: Config) -> np.ndarray:
    """A finite bound on |element| for each of the 24 values, then the extras if observed (raw units, before
    normalisation): the ego's speeds, and dp_e, which starts at most a perturbation past the section's length."""
    road = 2.0 * cfg.road.lane_width
    gap = cfg.road.section_length + cfg.observation.missing_gap + cfg.traffic.perturb_position
    dyn = cfg.dynamics
    per_role = [2.0 * road, gap, 2.0 * dyn.lateral_speed_max, dyn.longitudinal_speed_max, 1.0]
    extras = list(extra_bounds(cfg))
    if cfg.observation.section_end:
        extras[extra_names(cfg).index("dp_e")] += cfg.traffic.perturb_position
    return np.array(per_role * 4 + [2.0 * road, 2.0 * road, 2.0 * road, 1.0] + extras)


def observation_space(cfg: Config) -> spaces.Box:
    bound = observation_bounds(cfg)
    if cfg.observation.normalize:
        bound = bound / observation_scale(cfg)
    bound = bound.astype(np.float32)
    return spaces.Box(-bound, bound, dtype=np.float32)


def action_space(cfg: Config) -> spaces.Tuple:
    """Tuple(Discrete(3), Box(2)): k and (a_x lateral, a_y longitudinal) within Table 1's outer bounds."""
    dyn = cfg.dynamics
    bound = np.array([dyn.lateral_accel_bound, dyn.longitudinal_accel_bound], dtype=np.float32)
    return spaces.Tuple((spaces.Discrete(NUM_DECISIONS), spaces.Box(-bound, bound, dtype=np.float32)))
