"""What ends an episode (Sec. 3): collision, boundary exit, end of the section.

``collision``, ``boundary_exit`` and ``end_of_section`` take [E, N] / [E] arrays; the
simulation calls their component-major kernels (vehicles first, environments last).
"""

from __future__ import annotations

import numpy as np

from hybridlane.config import Config


def collision_rows(near: np.ndarray) -> np.ndarray:
    """``near`` [2, N-1, E]: |x_i - x_0| < width and |y_i - y_0| < length; any vehicle overlapping [E]."""
    return np.logical_or.reduce(np.logical_and(near[0], near[1]), axis=0)


def collision(x: np.ndarray, y: np.ndarray, cfg: Config) -> np.ndarray:
    """The ego's body (length x width, centred) overlaps any other vehicle's body [E]."""
    road = cfg.road
    overlap = (np.abs(x[:, 1:] - x[:, :1]) < road.vehicle_width) & (np.abs(y[:, 1:] - y[:, :1]) < road.vehicle_length)
    return overlap.any(axis=1)


def boundary_exit_rows(x0: np.ndarray, half_width: float, road_width: float) -> np.ndarray:
    """Part of the ego's body lies beyond a road edge [E] (x_0 - w/2 < 0 exactly when x_0 < w/2)."""
    out = np.less(x0, half_width)
    out |= np.greater(x0 + half_width, road_width)
    return out


def boundary_exit(x0: np.ndarray, cfg: Config) -> np.ndarray:
    """Part of the ego's body lies beyond a road edge (x < 0 or x > 2L) [E]."""
    half = 0.5 * cfg.road.vehicle_width
    return (x0 - half < 0.0) | (x0 + half > 2.0 * cfg.road.lane_width)


def end_of_section_rows(y: np.ndarray, section_length: float) -> np.ndarray:
    """Any vehicle's centre has reached the end of the section [E]; ``y`` is [N, E]."""
    return np.logical_or.reduce(np.greater_equal(y, section_length), axis=0)


def end_of_section(y: np.ndarray, cfg: Config) -> np.ndarray:
    """Any vehicle's centre has reached the end of the section [E]."""
    return (y >= cfg.road.section_length).any(axis=1)
