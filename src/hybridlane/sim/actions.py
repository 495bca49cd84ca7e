"""The hybrid action (Sec. 2.2, Table 1): a lane decision k and its accelerations.

``k = 0`` change left (a_x in [-a_x^b, -eps]), ``k = 1`` keep lane (a_x in [-eps, eps]),
``k = 2`` change right (a_x in [eps, a_x^b]); a_y in [-a_y^b, a_y^b] for every k.
The continuous parameters are ordered (a_x, a_y): **lateral first**, as in the paper's A_l.
"""

from __future__ import annotations

import numpy as np

from hybridlane.config import DynamicsConfig

CHANGE_LEFT, KEEP_LANE, CHANGE_RIGHT = 0, 1, 2
NUM_DECISIONS = 3


def parameter_bounds(dyn: DynamicsConfig) -> tuple[np.ndarray, np.ndarray]:
    """Table 1 as arrays: ``low[k]`` and ``high[k]`` of (a_x, a_y) for each k, shape [3, 2]."""
    b, eps, by = dyn.lateral_accel_bound, dyn.keep_lane_tolerance, dyn.longitudinal_accel_bound
    low = np.array([[-b, -by], [-eps, -by], [eps, -by]])
    high = np.array([[-eps, by], [eps, by], [b, by]])
    return low, high


PROJECTION_TOLERANCE = 1e-6  # m/s^2: a float32 action at a bound of Table 1 is not "projected"


def project_action(k: np.ndarray, params: np.ndarray, low: np.ndarray, high: np.ndarray):
    """Clip each (a_x, a_y) [E, 2] into the range that its k [E] allows; returns (a, projected [E])."""
    applied = np.maximum(params, low.take(k, axis=0))  # take: ~10x faster than low[k] at E = 4096
    np.minimum(applied, high.take(k, axis=0), out=applied)
    moved = np.subtract(applied, params)
    np.abs(moved, out=moved)
    moved = np.greater(moved, PROJECTION_TOLERANCE)
    return applied, moved[:, 0] | moved[:, 1]  # two columns: faster than any(axis=-1)


def validate_action(k: np.ndarray, params: np.ndarray) -> None:
    """Raise ValueError naming a NaN or infinite parameter, or a k outside {0, 1, 2}."""
    if not np.all(np.isfinite(params)):
        row = params[~np.all(np.isfinite(params), axis=-1)][0]
        bad = float(row[~np.isfinite(row)][0])
        raise ValueError(f"action parameters must be finite, got {bad!r} in (a_x, a_y) = {row.tolist()}")
    if np.any((k < 0) | (k >= NUM_DECISIONS)):
        bad = int(k[(k < 0) | (k >= NUM_DECISIONS)].ravel()[0])
        raise ValueError(f"lane decision k must be 0, 1 or 2, got {bad!r}")
