"""Neighbour roles V1..V4 (Sec. 2.1) and the ideal lane (Eq. 7-8), found every step.

V1 leads and V2 follows in the ego's current lane; V3 leads and V4 follows in the
adjacent lane (with two lanes, the other one). A vehicle belongs to the lane of its
centre; one level with the ego (dy = 0) counts as a follower (DECISIONS.md).

The simulation works component-major (vehicles on a leading axis, environments
last, see state.py): ``role_rows`` and ``ideal_lane_rows`` are its kernels;
``find_neighbours`` and ``ideal_lane`` are the same computations on [E, ...] arrays.
"""

from __future__ import annotations

import numpy as np

ROLE_NAMES = ("V1", "V2", "V3", "V4")  # current-lane leader, follower; adjacent-lane leader, follower
LEADER_V1, FOLLOWER_V2, LEADER_V3, FOLLOWER_V4 = range(4)
MISSING = -1

_ROLE_OFFSETS = np.where(np.eye(4, dtype=bool), 0.0, np.inf)  # [role row, vehicle's role]


def role_keys(num_vehicles: int, num_envs: int) -> np.ndarray:
    """[N-1, E]: the flat index ``i * E + e`` of vehicle i >= 1 of environment e in an [N, E] row."""
    return (np.arange(1, num_vehicles)[:, None] * num_envs + np.arange(num_envs)[None, :]).astype(np.intp)


def role_rows(rel: np.ndarray, gap: np.ndarray, other_lane: np.ndarray, keys: np.ndarray):
    """The nearest vehicle of each role, component-major.

    ``rel`` [N-1, E] is y_i - y_0 (> 0: ahead), ``gap`` its magnitude, ``other_lane`` [N-1, E]
    whether vehicle i is in the other lane, ``keys`` from ``role_keys``. Returns
    ``flat`` [4, E] (the flat [N, E] index of the role's vehicle; some real vehicle where
    the role is missing), ``found`` [4, E] and ``roles`` [4, E] (vehicle index, ``MISSING``).
    Ties go to the lowest vehicle index.
    """
    # role of every other vehicle: 0 V1, 1 V2 (same lane), 2 V3, 3 V4 (other lane); level counts as behind
    role = np.left_shift(other_lane.view(np.uint8), 1)
    role |= np.less_equal(rel, 0.0).view(np.uint8)
    # the gap in its own role's row, inf in the other three (a table look-up: branch-free, unlike np.where)
    gaps = _ROLE_OFFSETS.take(role, axis=1)  # [4, N-1, E]
    gaps += gap
    nearest = np.minimum.reduce(gaps, axis=1)  # [4, E] (the ufunc: no Python-level wrapper)
    found = nearest < np.inf
    # first vehicle at the minimum: its key, the keys of the others pushed beyond every key
    others = np.not_equal(gaps, nearest[:, None])
    flat = np.multiply(others, keys.size + keys.shape[1])
    flat += keys
    flat = np.minimum.reduce(flat, axis=1)
    roles = np.floor_divide(flat, keys.shape[1])
    np.copyto(roles, MISSING, where=~found)
    return flat, found, roles


def find_neighbours(y: np.ndarray, lanes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vehicle index of each role [E, 4] (``MISSING`` where none) and whether it exists [E, 4].

    ``y`` and ``lanes`` are [E, N] with the ego at index 0.
    """
    y, lanes = np.asarray(y, float).T, np.asarray(lanes).T
    rel = y[1:] - y[:1]
    _, found, roles = role_rows(rel, np.abs(rel), lanes[1:] != lanes[:1], role_keys(*y.shape))
    return roles.T, found.T


def ideal_lane_rows(ego_lane: np.ndarray, v1: np.ndarray, v3: np.ndarray,
                    previous: np.ndarray | None = None) -> np.ndarray:
    """Eq. 7 on the leaders' speeds (v_f where missing): the other lane when V3 is strictly faster;
    on a tie the previous ideal lane where ``previous`` is given (see ``ideal_lane``)."""
    by_eq_7 = np.where(v3 > v1, 3 - ego_lane, ego_lane)
    if previous is None:
        return by_eq_7
    return np.where(v3 == v1, previous, by_eq_7)


def ideal_lane(
    ego_lane: np.ndarray, roles: np.ndarray, found: np.ndarray, vy: np.ndarray, free_flow_speed: float,
    previous: np.ndarray | None = None,
) -> np.ndarray:
    """Eq. 7: the adjacent lane when its leader (V3) is strictly faster than the current one (V1).

    A missing leader counts as driving at the free-flow speed v_f. On a tie, Eq. 7 keeps
    the current lane; given ``previous`` [E] (``reward.ideal_lane_tie = "previous"``) a tie
    keeps the previous ideal lane instead, so that a lane becomes ideal only by being
    strictly faster, never by the ego braking or drifting across the line.
    """
    rows = np.arange(vy.shape[0])[:, None]
    leader_roles = roles[:, LEADER_V1 :: LEADER_V3 - LEADER_V1]  # V1 and V3
    leaders = np.where(found[:, LEADER_V1 :: LEADER_V3 - LEADER_V1], vy[rows, leader_roles], free_flow_speed)
    return ideal_lane_rows(ego_lane, leaders[:, 0], leaders[:, 1], previous)


def lane_centre(lane: np.ndarray, lane_width: float) -> np.ndarray:
    """Eq. 8: p_c = (n - 1) L + L / 2."""
    return (lane - 0.5) * lane_width
