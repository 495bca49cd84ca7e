"""The 24-value state S = (S1, S2) of Eq. 1-2 and 6, in the paper's order.

``S1`` (20 values): for each role V1..V4 (see neighbours.py), ego minus neighbour::

    [dx, dy, dvx, dvy, dn]   (m, m, m/s, m/s, lanes)   Eq. 2

``S2`` (4 values)::

    [dp_r, dp_l, dp_c, dn_0]  (m, m, m, lanes)          Eq. 6

with dp_r = x_0 (to the left/upper edge), dp_l = 2L - x_0 (to the right/lower edge),
dp_c = |x_0 - p_c*| (to the ideal lane's centreline), dn_0 = n_0 - n_0*.

With ``observation.ego_speed`` (ours, off in both presets) two values follow::

    [v_x0, v_y0]              (m/s, m/s)

the ego's own speeds. The paper's state has them only as differences to neighbours, and a
missing neighbour's sentinel drives at the ego's speed, so without them the state does not
determine R3 (Eq. 14-16), the efficiency term or the time gap, which all depend on v_y0.

With ``observation.section_end`` (ours, off in both presets) one value follows those::

    [dp_e]                    (m)

dp_e = L_s - y_0, the ego's distance to the end of the section (``road.section_length``). The
episode ends when the first vehicle reaches that end (Sec. 3), and its neighbours' distances
follow from dp_e and their dy, so the state then shows how much road is left to settle on.

A missing neighbour is a sentinel (DECISIONS.md): ``observation.missing_gap`` ahead
(leaders) or behind (followers) on the centreline of its role's lane, at the ego's
longitudinal speed and with no lateral speed. Its |dy| is at least delta_2 and the
headway d, so it triggers no safety penalty and leaves R3 at the free-flow speed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hybridlane.config import Config
from hybridlane.sim.neighbours import ROLE_NAMES

FEATURES = ("dx", "dy", "dvx", "dvy", "dn")
ROAD_FEATURES = ("dp_r", "dp_l", "dp_c", "dn_0")
EGO_SPEED_FEATURES = ("v_x0", "v_y0")  # observation.ego_speed
SECTION_END_FEATURES = ("dp_e",)  # observation.section_end


@dataclass(frozen=True)
class OptionalFeature:
    """A group of values after the 24, observed where ``observation.<flag>`` is set."""

    flag: str
    names: tuple[str, ...]
    scale: Callable[[Config], tuple[float, ...]]  # per value, in its unit: the divisor where normalised


# The values after the 24, in their order in the observation (``extra_values`` builds them in this order).
OPTIONAL_FEATURES: tuple[OptionalFeature, ...] = (
    OptionalFeature("ego_speed", EGO_SPEED_FEATURES,
                    lambda cfg: (cfg.dynamics.lateral_speed_max, cfg.dynamics.longitudinal_speed_max)),  # m/s
    OptionalFeature("section_end", SECTION_END_FEATURES, lambda cfg: (cfg.road.section_length,)),  # m
)
OBSERVATION_NAMES: tuple[str, ...] = tuple(f"{r}.{f}" for r in ROLE_NAMES for f in FEATURES) + ROAD_FEATURES
OBSERVATION_SIZE = len(OBSERVATION_NAMES)  # 24: the paper's state
_LEADER_SIGN = np.array([-1.0, 1.0, -1.0, 1.0])  # dy = y_0 - y_i is negative for a leader
_ADJACENT = np.array([False, False, True, True])  # V3 and V4 are in the adjacent lane


def sentinel_table(cfg: Config) -> np.ndarray:
    """[5, 4, 3]: the sentinel (dx, dy, dvx, dvy, dn) of each role for an ego in lane 1 or 2 (last axis),
    less the ego's own x (to add to dx) and v_x (to add to dvx). Column 0 is unused."""
    ego_lane = np.arange(3.0)
    role_lane = np.where(_ADJACENT[:, None], 3.0 - ego_lane, ego_lane)  # [4, 3]
    table = np.zeros((5, 4, 3))
    table[0] = -((role_lane - 0.5) * cfg.road.lane_width)
    table[1] = (_LEADER_SIGN * cfg.observation.missing_gap)[:, None]
    table[4] = ego_lane - role_lane
    return table


def neighbour_rows(data: np.ndarray, lanes: np.ndarray, flat: np.ndarray, found: np.ndarray,
                   table: np.ndarray, out: np.ndarray) -> None:
    """S1 component-major into ``out`` [5, 4, E] (feature, role, environment), sentinels where missing.

    ``data`` is the state [6, N, E] (state.py), ``lanes`` [N, E], ``flat``/``found`` [4, E] from
    ``neighbours.role_rows``, ``table`` from ``sentinel_table``.
    """
    n, e = lanes.shape
    np.subtract(data[:4, 0, None], data.reshape(6, n * e)[:4].take(flat, axis=1), out=out[:4])
    np.subtract(lanes[0], lanes.take(flat), out=out[4])
    sentinel = table.take(lanes[0], axis=2)  # Sentinel: in the role's lane (own for V1/V2, other for V3/V4)
    sentinel[0] += data[0, 0]
    sentinel[2] += data[2, 0]
    np.copyto(out, sentinel, where=~found)


def neighbour_block(kinematics: np.ndarray, lanes: np.ndarray, roles: np.ndarray, found: np.ndarray,
                    cfg: Config) -> np.ndarray:
    """S1 as [E, 4, 5]: (dx, dy, dvx, dvy, dn) of each role, sentinels where missing.

    ``kinematics`` is [E, N, 4] (x, y, vx, vy), ``lanes`` [E, N], ``roles``/``found`` [E, 4].
    """
    e, n = lanes.shape
    data = np.zeros((6, n, e))
    data[:4] = np.asarray(kinematics, float).transpose(2, 1, 0)
    flat = np.where(roles == -1, n - 1, roles).T * e + np.arange(e)  # a missing role reads a real row
    out = np.empty((5, 4, e))
    neighbour_rows(data, np.ascontiguousarray(np.asarray(lanes).T), flat, np.asarray(found).T,
                   sentinel_table(cfg), out)
    return out.transpose(2, 1, 0).copy()


def road_rows(x0: np.ndarray, ego_lane: np.ndarray, target_lane: np.ndarray, centres: np.ndarray,
              out: np.ndarray, offset: np.ndarray, road_width: float) -> None:
    """S2 of Eq. 6 into ``out`` [4, E]; ``offset`` [E] receives x_0 - p_c* (Eq. 8; ``centres[n]``)."""
    out[0] = x0
    np.subtract(road_width, x0, out=out[1])
    np.subtract(x0, centres.take(target_lane), out=offset)
    np.abs(offset, out=out[2])
    np.subtract(ego_lane, target_lane, out=out[3])


def road_block(x0: np.ndarray, ego_lane: np.ndarray, target_lane: np.ndarray, cfg: Config) -> np.ndarray:
    """S2 as [E, 4]: (dp_r, dp_l, dp_c, dn_0) of Eq. 6."""
    width = cfg.road.lane_width
    out, offset = np.empty((4, x0.shape[0])), np.empty(x0.shape[0])
    road_rows(x0, ego_lane, target_lane, (np.arange(3) - 0.5) * width, out, offset, 2.0 * width)
    return out.T.copy()


def normalisation_scale(cfg: Config) -> np.ndarray:
    """Fixed divisors of the optional normalisation: road width, sentinel gap, speed bounds, lanes."""
    road = 2.0 * cfg.road.lane_width
    per_role = [road, cfg.observation.missing_gap, cfg.dynamics.lateral_speed_max,
                cfg.dynamics.longitudinal_speed_max, 1.0]
    return np.array(per_role * 4 + [road, road, road, 1.0])


def _observed(cfg: Config) -> tuple[OptionalFeature, ...]:
    return tuple(group for group in OPTIONAL_FEATURES if getattr(cfg.observation, group.flag))


def extra_names(cfg: Config) -> tuple[str, ...]:
    """The names of the values after the paper's 24: the ego's speeds, then dp_e, where enabled."""
    return tuple(name for group in _observed(cfg) for name in group.names)


def observation_names(cfg: Config) -> tuple[str, ...]:
    """The names of the observation's values: the 24 of the paper, then ``extra_names``."""
    return OBSERVATION_NAMES + extra_names(cfg)


def observation_size(cfg: Config) -> int:
    """24, plus 2 with ``observation.ego_speed`` and 1 with ``observation.section_end``."""
    return len(observation_names(cfg))


def extra_bounds(cfg: Config) -> np.ndarray:
    """The scale of each value after the 24: the speed bounds (m/s) of (v_x0, v_y0), the section's length
    (m) of dp_e. They are the divisors where normalised; environments/spaces.py bounds the Box with them."""
    return np.array([bound for group in _observed(cfg) for bound in group.scale(cfg)], dtype=float)


def observation_scale(cfg: Config) -> np.ndarray:
    """``normalisation_scale`` over every value of the observation, the extras included."""
    return np.concatenate((normalisation_scale(cfg), extra_bounds(cfg)))


def extra_values(ego: np.ndarray, ego_speed: bool, section_length: float | None) -> np.ndarray:
    """The values after the 24 [X, E] from the ego's state ``ego`` [6, E] (x, y, v_x, v_y, ...): (v_x0, v_y0)
    if ``ego_speed``, dp_e = L_s - y_0 if ``section_length`` is not None."""
    rows = [ego[2], ego[3]] if ego_speed else []
    if section_length is not None:
        rows.append(section_length - ego[1])
    return np.stack(rows)


def with_extras(obs: np.ndarray, extras: np.ndarray, scale: np.ndarray | None) -> np.ndarray:
    """The 24 values ``obs`` [E, 24] float32 followed by ``extras`` [X, E] (``extra_values``), divided by
    ``scale`` [X] (``extra_bounds``) where normalised."""
    if scale is not None:
        extras = extras / scale[:, None]
    return np.concatenate((obs, extras.T.astype(np.float32)), axis=1)


def assemble(block: np.ndarray, road: np.ndarray, scale: np.ndarray | None) -> np.ndarray:
    obs = np.concatenate((block.reshape(block.shape[0], -1), road), axis=1)
    if scale is not None:
        obs = obs / scale
    return obs.astype(np.float32)


def assemble_rows(rows: np.ndarray, scale: np.ndarray | None) -> np.ndarray:
    """The observations [E, 24] float32 (C order) from the component-major values ``rows`` [24, E]."""
    if scale is not None:
        rows = rows / scale[:, None]
    return rows.T.astype(np.float32, order="C")
