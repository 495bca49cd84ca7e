"""The five reward terms of Sec. 2.3 (Eq. 11-18) and their weighted total (Eq. 19).

Distances are magnitudes (DECISIONS.md). Every log term is bounded below by R^b,
so a zero distance gives R^b, never -inf:  max(log2(d / delta), R^b)
= log2(max(d / delta, 2^R^b)).
"""

from __future__ import annotations

import numpy as np

from hybridlane.config import Config

# R1..R5 of the paper, then our comfort, efficiency, inverse-TTC and time-gap terms (weight 0 in the paper preset)
TERM_NAMES = ("safety_vehicles", "safety_boundary", "car_following", "lane_keeping", "lane_changing", "comfort",
              "efficiency", "inverse_ttc", "time_gap")


def bounded_log2(distance: np.ndarray, threshold: float, bound: float) -> np.ndarray:
    """max(log2(distance / threshold), R^b)."""
    return np.log2(np.maximum(distance / threshold, 2.0**bound))


def safety_vehicles_rows(dist: np.ndarray, found: np.ndarray, thresholds: np.ndarray, floor: float,
                         out: np.ndarray | None = None, near: np.ndarray | None = None) -> np.ndarray:
    """R1 component-major: ``dist`` [2, 4, E] the (|dx|, |dy|) of each role, ``found`` [4, E],
    ``thresholds`` [2, 1, 1] = (delta_1, delta_2), ``floor`` = 2^R^b; the sum over roles [E].
    ``near`` is ``dist < thresholds`` if the caller has it."""
    if near is None:
        near = dist < thresholds
    risk = np.logical_and(near[0], near[1])
    risk &= found
    ratio = np.divide(dist, thresholds)
    np.maximum(ratio, floor, out=ratio)
    np.log2(ratio, out=ratio, where=risk)  # only where it counts (elsewhere ratio is left as is, unused)
    return np.add.reduce(np.add(ratio[1], ratio[0]), axis=0, where=risk, out=out)


def safety_vehicles(block: np.ndarray, found: np.ndarray, cfg: Config) -> np.ndarray:
    """R1 (Eq. 11-12): sum over the roles within delta_1 laterally *and* delta_2 longitudinally."""
    rc = cfg.reward
    dist = np.abs(np.asarray(block)[..., :2]).transpose(2, 1, 0)
    return safety_vehicles_rows(dist, np.asarray(found).T, np.array([rc.delta_1, rc.delta_2])[:, None, None],
                                2.0**rc.bound)


def safety_boundary_rows(edges: np.ndarray, delta_3: float, floor: float, out: np.ndarray | None = None):
    """R2 component-major: ``edges`` [2, E] = (x_0, 2L - x_0), the distances to the upper and lower edge."""
    logs = np.log2(np.maximum(edges / delta_3, floor))
    near = edges < delta_3
    if out is None:
        out = np.empty(edges.shape[1:])
    out.fill(0.0)
    np.copyto(out, logs[0], where=near[0])
    np.copyto(out, logs[1], where=near[1])  # the lower edge first, as in Eq. 13
    return out


def safety_boundary(x0: np.ndarray, cfg: Config) -> np.ndarray:
    """R2 (Eq. 13): the ego's centre within delta_3 of the lower (right) or upper (left) edge."""
    rc = cfg.reward
    edges = np.stack((x0, 2.0 * cfg.road.lane_width - x0))
    return safety_boundary_rows(edges, rc.delta_3, 2.0**rc.bound)


def desired_speed(gap: np.ndarray, has_leader: np.ndarray, cfg: Config) -> np.ndarray:
    """Eq. 15-16: v_f beyond the headway d = tau v_f + d_s (or with no leader), else max(0, (gap - d_s) / tau)."""
    rc, v_f = cfg.reward, cfg.road.free_flow_speed
    return desired_speed_rows(gap, has_leader, rc.tau, rc.standstill_distance, v_f)


def desired_speed_rows(gap, has_leader, tau: float, standstill: float, v_f: float) -> np.ndarray:
    headway = tau * v_f + standstill
    following = np.maximum(0.0, (gap - standstill) / tau)
    close = gap < headway
    close &= has_leader
    return np.where(close, following, v_f)


def car_following_rows(gap, has_leader, vy0, tau: float, standstill: float, v_f: float, bound: float,
                       out: np.ndarray | None = None) -> np.ndarray:
    """R3 of Eq. 14 with the constants unpacked (see ``car_following``)."""
    err = desired_speed_rows(gap, has_leader, tau, standstill, v_f)
    err -= vy0
    np.square(err, out=err)
    np.negative(err, out=err)
    return np.maximum(bound, err, out=out)


def car_following(gap: np.ndarray, has_leader: np.ndarray, vy0: np.ndarray, cfg: Config) -> np.ndarray:
    """R3 (Eq. 14): max(R^b, -(v* - v_y0)^2), the gap to the current leader V1 centre to centre; the floor
    is ``car_following_bound`` (R^b unless ``reward.car_following_bound_scale`` lowers it)."""
    rc = cfg.reward
    return car_following_rows(gap, has_leader, vy0, rc.tau, rc.standstill_distance, cfg.road.free_flow_speed,
                              car_following_bound(rc))


def car_following_bound(rc) -> float:
    """R3's floor: R^b times ``reward.car_following_bound_scale`` (1 = Eq. 14)."""
    return rc.bound * rc.car_following_bound_scale


def lane_keeping(x0: np.ndarray, ideal_centre: np.ndarray, cfg: Config | None = None) -> np.ndarray:
    """R4 (Eq. 17): -(x_0 - p_c*)^2, plus ``reward.lane_keeping_linear`` times twice the offset and at most the
    sum at ``reward.lane_keeping_cap`` when there are those."""
    if cfg is None:
        return lane_keeping_rows(x0 - ideal_centre)
    return lane_keeping_rows(x0 - ideal_centre, lane_keeping_ceiling(cfg.reward), lane_keeping_slope(cfg.reward))


def lane_keeping_slope(rc) -> float:
    """R4's slope at the centre (m): twice ``reward.lane_keeping_linear``, 0 for Eq. 17."""
    return 2.0 * rc.lane_keeping_linear


def lane_keeping_ceiling(rc) -> float:
    """R4's largest penalty (m^2), its value at ``reward.lane_keeping_cap``: inf when the cap is 0 (Eq. 17)."""
    cap = rc.lane_keeping_cap
    return cap * (cap + lane_keeping_slope(rc)) if cap > 0 else np.inf


def lane_keeping_rows(offset: np.ndarray, ceiling: float = np.inf, slope: float = 0.0,
                      out: np.ndarray | None = None) -> np.ndarray:
    """R4 from the offset x_0 - p_c*: -|offset| (|offset| + slope), at most ``ceiling``; slope 0 is Eq. 17's square."""
    if slope == 0.0:
        out = np.square(offset, out=out)
    else:
        out = np.abs(offset, out=out)
        np.multiply(out, out + slope, out=out)
    np.minimum(out, ceiling, out=out)
    return np.negative(out, out=out)


def lane_changing(vx0: np.ndarray, ego_lane: np.ndarray, target_lane: np.ndarray, cfg: Config) -> np.ndarray:
    """R5 (Eq. 18, read with the text's sign): reward lateral motion towards the ideal lane.

    ``sign``:  +|R^b| towards it, -|R^b| away from it, 0 in it or with no lateral speed.
    ``speed``: |R^b| v_x (n* - n0) / v_x,max, proportional to the speed towards it.
    """
    return lane_changing_rows(vx0, ego_lane, target_lane, cfg.reward.lane_changing_form == "sign",
                              abs(cfg.reward.bound), cfg.dynamics.lateral_speed_max)


def lane_changing_rows(vx0, ego_lane, target_lane, sign: bool, magnitude: float, vx_max: float,
                       out: np.ndarray | None = None) -> np.ndarray:
    """R5 with the constants unpacked (see ``lane_changing``)."""
    towards = vx0 * (target_lane - ego_lane)
    if sign:
        np.sign(towards, out=towards)
    else:
        towards /= vx_max
        np.clip(towards, -1.0, 1.0, out=towards)
    return np.multiply(magnitude, towards, out=out)


def comfort(ax0: np.ndarray, ay0: np.ndarray) -> np.ndarray:
    """Ours, not the paper's: -(a_x^2 + a_y^2) of the ego's applied accelerations, the
    per-step quantity of the comfort metric (Eq. 29), which the paper evaluates but whose
    reward never asks for it. Weighted by ``reward.weights.comfort`` (0 = the paper)."""
    return -(ax0 * ax0 + ay0 * ay0)


def comfort_rows(accel0: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """The comfort term from the ego's (a_x, a_y) [2, E]."""
    sq = np.square(accel0)
    out = np.add(sq[0], sq[1], out=out)
    return np.negative(out, out=out)


def efficiency(vy0: np.ndarray, cfg: Config) -> np.ndarray:
    """Ours, not the paper's: min(v_y0, v_f) / v_f, the ego's speed as a fraction of free flow.

    R3's desired speed (Eq. 15-16) is the gap-based one behind a close leader, so following
    a 5 m/s car scores as well as driving free at v_f and nothing pays for overtaking
    (DECISIONS.md, "What a trial run showed"). Positive, like highway-env's high-speed
    reward, so that ending the episode early never pays; capped at v_f so that R3 alone
    governs the speed above it. Once settled behind a leader the ego's speed is the
    leader's whatever the gap, so the settled time gap is still R3's.
    Weighted by ``reward.weights.efficiency`` (0 = the paper)."""
    return efficiency_rows(vy0, cfg.road.free_flow_speed)


def efficiency_rows(vy0: np.ndarray, v_f: float, out: np.ndarray | None = None) -> np.ndarray:
    """The efficiency term with v_f unpacked (see ``efficiency``)."""
    out = np.minimum(vy0, v_f, out=out)
    return np.divide(out, v_f, out=out)


def inverse_ttc(block: np.ndarray, found: np.ndarray, cfg: Config) -> np.ndarray:
    """Ours, not the paper's: minus the largest inverse TTC (1/s) against the roles V1..V4.

    The per-step quantity of Eq. 30's metric as experiments/metrics.py reads it (closing
    speed over the centre gap; longitudinal within delta_1 laterally, lateral within
    delta_2 longitudinally and with the bodies apart laterally), so that the reward asks
    for what Table 4 measures: R1 counts distance only, never closing speed. Bounded by
    1 / dt (a time to collision of one physics step). Weighted by
    ``reward.weights.inverse_ttc`` (0 = the paper)."""
    rc = cfg.reward
    rows = np.asarray(block, float).transpose(2, 1, 0)  # [5, 4, E]
    return inverse_ttc_rows(rows, np.abs(rows[:2]), np.asarray(found).T, *inverse_ttc_thresholds(rc),
                            cfg.road.vehicle_width, 1.0 / cfg.dynamics.dt, threshold=rc.inverse_ttc_threshold)


def inverse_ttc_thresholds(rc) -> tuple[float, float]:
    """(delta_1, delta_2) of the inverse-TTC term: Table 2's, widened by the term's margins."""
    return rc.delta_1 + rc.inverse_ttc_delta_1_margin, rc.delta_2 + rc.inverse_ttc_delta_2_margin


def inverse_ttc_rows(block: np.ndarray, dist: np.ndarray, found: np.ndarray, delta_1: float, delta_2: float,
                     vehicle_width: float, cap: float, out: np.ndarray | None = None,
                     near: np.ndarray | None = None, threshold: float = 0.0) -> np.ndarray:
    """The inverse-TTC term component-major: ``block`` [5, 4, E] (dx, dy, dvx, dvy, dn per role),
    ``dist`` [2, 4, E] its (|dx|, |dy|), ``found`` [4, E]; minus the maximum over roles [E], less
    ``threshold`` (``reward.inverse_ttc_threshold``) and floored at 0 when that is set.
    ``near`` [2, 4, E] is (|dx| < delta_1, |dy| < delta_2) if the caller has it."""
    if near is None:
        near = dist < np.array([delta_1, delta_2])[:, None, None]
    # closing speeds, lateral (-sign(dx) dvx) and longitudinal (-sign(dy) dvy), [2, 4, E]
    closing = np.sign(block[:2])
    closing *= block[2:4]
    np.negative(closing, out=closing)
    lateral = near[1] & found  # within delta_2 longitudinally and with the bodies apart laterally
    lateral &= dist[0] >= vehicle_width
    closing[0] *= lateral
    closing[1] *= near[0] & found  # within delta_1 laterally; a masked speed becomes +-0, not closing
    rate = np.zeros_like(closing)  # closing implies a gap > 0
    np.divide(closing, dist, out=rate, where=closing > 0)
    worst = np.minimum(np.maximum.reduce(rate.reshape(-1, rate.shape[-1]), axis=0), cap, out=out)
    if threshold:  # the hinge: only the part above the threshold costs
        np.subtract(worst, threshold, out=worst)
        np.maximum(worst, 0.0, out=worst)
    return np.negative(worst, out=worst)


def time_gap(gap: np.ndarray, has_leader: np.ndarray, vy0: np.ndarray, cfg: Config) -> np.ndarray:
    """Ours, not the paper's: minus the time gap's relative error beyond the tolerance.

    T = (gap - d_s) / v_y0 is the time gap to the leader of the ideal lane (``gap`` centre to centre,
    as R3's and criterion 5's): V1 once the ego is in the ideal lane, V3 before it crosses. The term
    is -min(max(|T / tau - 1| - tolerance, 0), cap) while that leader exists, 0 otherwise. R3
    (Eq. 14) asks for the desired speed of Eq. 15-16, whose equilibrium is this gap, but with the
    floor R^b and the comfort and inverse-TTC terms an ego that never closes up on its new leader
    pays less than one that does. The hinge is zero in the band that criterion 5 accepts, so it
    pays for reaching the band and for nothing else; counting V3 before the crossing means that
    staying out of the ideal lane does not escape it. Weighted by ``reward.weights.time_gap``
    (0 = the paper)."""
    rc = cfg.reward
    return time_gap_rows(gap, has_leader, vy0, rc.tau, rc.standstill_distance, rc.time_gap_tolerance,
                         rc.time_gap_cap)


def time_gap_rows(gap, counts, vy0, tau: float, standstill: float, tolerance: float, cap: float,
                  out: np.ndarray | None = None) -> np.ndarray:
    """The time-gap term with the constants unpacked (see ``time_gap``); ``counts`` [E] is "the ideal
    lane has a leader". A stopped ego (v_y0 <= 0) has an unbounded time gap: the cap."""
    moving = np.greater(vy0, 0.0)
    err = np.subtract(gap, standstill)
    err /= np.multiply(tau, np.where(moving, vy0, 1.0))
    err -= 1.0
    np.abs(err, out=err)
    err -= tolerance
    np.maximum(err, 0.0, out=err)
    np.minimum(err, cap, out=err)
    np.copyto(err, cap, where=~moving)
    err *= counts
    return np.negative(err, out=out)


def time_gap_progress_rows(gap, counts, vy0, dvy, ay0, tau: float, standstill: float, tolerance: float,
                           cap: float, progress: float, dt: float) -> np.ndarray:
    """``reward.time_gap_progress``'s part of the time-gap term [E]: ``progress`` times dt dPhi/dt, Phi = -h,
    h = min(max(|e| - tolerance, 0), cap), e = (gap - d_s) / (tau v_y0) - 1, from the current state: the gap
    closes at -dvy (dvy = v_y0 - v_y,leader, the state's S1) and de/dt = (-dvy v_y0 - (gap - d_s) a_y0) /
    (tau v_y0^2). h moves only between the tolerance and the cap; 0 without a leader or at a standstill."""
    moving = np.greater(vy0, 0.0)
    v = np.where(moving, vy0, 1.0)
    headway = np.subtract(gap, standstill)
    e = headway / (tau * v) - 1.0
    de_dt = (-dvy * v - headway * ay0) / (tau * v * v)
    beyond = np.abs(e) - tolerance
    active = moving & counts & (beyond > 0.0) & (beyond < cap)
    return np.where(active, -progress * dt * np.sign(e) * de_dt, 0.0)


def time_left_rows(y: np.ndarray, vy: np.ndarray, section_length: float) -> np.ndarray:
    """When the episode's end comes (s) at constant speeds: the least (section_length - y) / v_y over the
    vehicles ``y``, ``vy`` [N, E] that move forward [E]; inf where none does (``reward.time_gap_window``)."""
    moving = vy > 0.0
    left = np.divide(section_length - y, np.where(moving, vy, 1.0))
    return np.where(moving, left, np.inf).min(axis=0)


def weight_vector(cfg: Config) -> np.ndarray:
    w = cfg.reward.weights
    return np.array([w.safety_vehicles, w.safety_boundary, w.car_following, w.lane_keeping, w.lane_changing,
                     w.comfort, w.efficiency, w.inverse_ttc, w.time_gap])
