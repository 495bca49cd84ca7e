"""The five reward terms of Sec. 2.3 (Eq. 11-18) and their weighted total (Eq. 19).

Distances are magnitudes (DECISIONS.md). Every log term is bounded below by R^b,
so a zero distance gives R^b, never -inf:  max(log2(d / delta), R^b)
= log2(max(d / delta, 2^R^b)).
"""

from __future__ import annotations

import numpy as np

from hybridlane.config import Config

# R1..R5 of the paper, then our comfort and efficiency terms (weight 0 in the paper preset)
TERM_NAMES = ("safety_vehicles", "safety_boundary", "car_following", "lane_keeping", "lane_changing", "comfort",
              "efficiency", "inverse_ttc")


def bounded_log2(distance: np.ndarray, threshold: float, bound: float) -> np.ndarray:
    """max(log2(distance / threshold), R^b)."""
    return np.log2(np.maximum(distance / threshold, 2.0**bound))


def safety_vehicles(block: np.ndarray, found: np.ndarray, cfg: Config) -> np.ndarray:
    """R1 (Eq. 11-12): sum over the roles within delta_1 laterally *and* delta_2 longitudinally."""
    rc = cfg.reward
    adx, ady = np.abs(block[..., 0]), np.abs(block[..., 1])
    risk = found & (ady < rc.delta_2) & (adx < rc.delta_1)
    per_role = bounded_log2(ady, rc.delta_2, rc.bound) + bounded_log2(adx, rc.delta_1, rc.bound)
    return np.where(risk, per_role, 0.0).sum(axis=1)


def safety_boundary(x0: np.ndarray, cfg: Config) -> np.ndarray:
    """R2 (Eq. 13): the ego's centre within delta_3 of the lower (right) or upper (left) edge."""
    rc = cfg.reward
    lower, upper = 2.0 * cfg.road.lane_width - x0, x0
    return np.where(
        lower < rc.delta_3, bounded_log2(lower, rc.delta_3, rc.bound),
        np.where(upper < rc.delta_3, bounded_log2(upper, rc.delta_3, rc.bound), 0.0),
    )


def desired_speed(gap: np.ndarray, has_leader: np.ndarray, cfg: Config) -> np.ndarray:
    """Eq. 15-16: v_f beyond the headway d = tau v_f + d_s (or with no leader), else max(0, (gap - d_s) / tau)."""
    rc, v_f = cfg.reward, cfg.road.free_flow_speed
    headway = rc.tau * v_f + rc.standstill_distance
    following = np.maximum(0.0, (gap - rc.standstill_distance) / rc.tau)
    return np.where(has_leader & (gap < headway), following, v_f)


def car_following(gap: np.ndarray, has_leader: np.ndarray, vy0: np.ndarray, cfg: Config) -> np.ndarray:
    """R3 (Eq. 14): max(R^b, -(v* - v_y0)^2), the gap to the current leader V1 centre to centre."""
    return np.maximum(cfg.reward.bound, -((desired_speed(gap, has_leader, cfg) - vy0) ** 2))


def lane_keeping(x0: np.ndarray, ideal_centre: np.ndarray) -> np.ndarray:
    """R4 (Eq. 17): -(x_0 - p_c*)^2."""
    return -((x0 - ideal_centre) ** 2)


def lane_changing(vx0: np.ndarray, ego_lane: np.ndarray, target_lane: np.ndarray, cfg: Config) -> np.ndarray:
    """R5 (Eq. 18, read with the text's sign): reward lateral motion towards the ideal lane.

    ``sign``:  +|R^b| towards it, -|R^b| away from it, 0 in it or with no lateral speed.
    ``speed``: |R^b| v_x (n* - n_0) / v_x,max, proportional to the speed towards it.
    """
    towards = vx0 * (target_lane - ego_lane)
    if cfg.reward.lane_changing_form == "sign":
        return abs(cfg.reward.bound) * np.sign(towards)
    return abs(cfg.reward.bound) * np.clip(towards / cfg.dynamics.lateral_speed_max, -1.0, 1.0)


def comfort(ax0: np.ndarray, ay0: np.ndarray) -> np.ndarray:
    """Ours, not the paper's: -(a_x^2 + a_y^2) of the ego's applied accelerations, the
    per-step quantity of the comfort metric (Eq. 29), which the paper evaluates but whose
    reward never asks for it. Weighted by ``reward.weights.comfort`` (0 = the paper)."""
    return -(ax0 * ax0 + ay0 * ay0)


def efficiency(vy0: np.ndarray, cfg: Config) -> np.ndarray:
    """Ours, not the paper's: min(v_y0, v_f) / v_f, the ego's speed as a fraction of free flow.

    R3's desired speed (Eq. 15-16) is the gap-based one behind a close leader, so following
    a 5 m/s car scores as well as driving free at v_f and nothing pays for overtaking
    (DECISIONS.md, "What a trial run showed"). Positive, like highway-env's high-speed
    reward, so that ending the episode early never pays; capped at v_f so that R3 alone
    governs the speed above it. Once settled behind a leader the ego's speed is the
    leader's whatever the gap, so the settled time gap is still R3's.
    Weighted by ``reward.weights.efficiency`` (0 = the paper)."""
    v_f = cfg.road.free_flow_speed
    return np.minimum(vy0, v_f) / v_f


def inverse_ttc(block: np.ndarray, found: np.ndarray, cfg: Config) -> np.ndarray:
    """Ours, not the paper's: minus the largest inverse TTC (1/s) against the roles V1..V4.

    The per-step quantity of Eq. 30's metric as experiments/metrics.py reads it (closing
    speed over the centre gap; longitudinal within delta_1 laterally, lateral within
    delta_2 longitudinally and with the bodies apart laterally), so that the reward asks
    for what Table 4 measures: R1 counts distance only, never closing speed. Bounded by
    1 / dt (a time to collision of one physics step). Weighted by
    ``reward.weights.inverse_ttc`` (0 = the paper)."""
    rc = cfg.reward
    dx, dy, dvx, dvy = block[..., 0], block[..., 1], block[..., 2], block[..., 3]
    adx, ady = np.abs(dx), np.abs(dy)
    lon_closing = np.where(found & (adx < rc.delta_1), -np.sign(dy) * dvy, 0.0)
    lat_closing = np.where(found & (ady < rc.delta_2) & (adx >= cfg.road.vehicle_width), -np.sign(dx) * dvx, 0.0)
    cap = 1.0 / cfg.dynamics.dt
    lon, lat = np.zeros_like(lon_closing), np.zeros_like(lat_closing)  # closing implies a gap > 0
    np.divide(lon_closing, ady, out=lon, where=lon_closing > 0)
    np.divide(lat_closing, adx, out=lat, where=lat_closing > 0)
    return -np.minimum(np.maximum(lon, lat).max(axis=1), cap)


def weight_vector(cfg: Config) -> np.ndarray:
    w = cfg.reward.weights
    return np.array([w.safety_vehicles, w.safety_boundary, w.car_following, w.lane_keeping, w.lane_changing,
                     w.comfort, w.efficiency, w.inverse_ttc])
