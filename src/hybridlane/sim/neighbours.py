"""Neighbour roles V1..V4 (Sec. 2.1) and the ideal lane (Eq. 7-8), found every step.

V1 leads and V2 follows in the ego's current lane; V3 leads and V4 follows in the
adjacent lane (with two lanes, the other one). A vehicle belongs to the lane of its
centre; one level with the ego (dy = 0) counts as a follower (DECISIONS.md).
"""

from __future__ import annotations

import numpy as np

ROLE_NAMES = ("V1", "V2", "V3", "V4")  # current-lane leader, follower; adjacent-lane leader, follower
LEADER_V1, FOLLOWER_V2, LEADER_V3, FOLLOWER_V4 = range(4)
MISSING = -1


_ROLE_IDS = np.arange(4)[None, :, None]


def find_neighbours(y: np.ndarray, lanes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vehicle index of each role [E, 4] (``MISSING`` where none) and whether it exists [E, 4].

    ``y`` and ``lanes`` are [E, N] with the ego at index 0.
    """
    rel = y[:, 1:] - y[:, :1]  # > 0: ahead of the ego
    # role of every other vehicle: 0 V1, 1 V2 (same lane), 2 V3, 3 V4 (other lane); level counts as behind
    role = 2 * (lanes[:, 1:] != lanes[:, :1]) + (rel <= 0)
    gap = np.where(role[:, None, :] == _ROLE_IDS, np.abs(rel)[:, None, :], np.inf)  # [E, 4, N-1]
    nearest = gap.argmin(axis=2)
    found = gap.min(axis=2) < np.inf
    return np.where(found, nearest + 1, MISSING), found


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
    by_eq_7 = np.where(leaders[:, 1] > leaders[:, 0], 3 - ego_lane, ego_lane)
    if previous is None:
        return by_eq_7
    return np.where(leaders[:, 1] == leaders[:, 0], previous, by_eq_7)


def lane_centre(lane: np.ndarray, lane_width: float) -> np.ndarray:
    """Eq. 8: p_c = (n - 1) L + L / 2."""
    return (lane - 0.5) * lane_width
