"""The fast path of ``Simulation.step``: one numba-compiled kernel runs a whole decision step.

The NumPy ``*_rows`` kernels (kinematics.py, neighbours.py, observation.py, rewards.py,
events.py) are the reference implementation; ``Simulation(backend="numpy")`` runs them.
At one environment their cost is per NumPy call (some 130 calls of 0.3-1 us per physics
step), so ``Simulation(backend="numba")`` (the default with the built-in scripted traffic)
runs this module instead: loops over environments, physics steps and vehicles in compiled
code, called once per decision step. Every quantity is computed with the reference's
operations in the reference's order (compiled without fastmath, so no reassociation or
fused multiply-add), and the results are bit for bit those of the NumPy path
(tests/test_fused.py), with two pieces left to NumPy because its transcendentals are not
libm's (SIMD implementations on some CPUs):

- scenario 4's profile accelerations a(t) (a cosine) are evaluated by
  ``AccelerationProfile`` itself before the kernel, at the times of the decision's physics
  steps (they depend on t and the profile only, not on the state);
- the base-2 logarithms of R1 and R2 (Eq. 11-13): the kernel stores their arguments
  (``lg``) and which roles and edges need them (``lmask``), the caller takes ``np.log2``
  of them in place, and ``finish_log_terms`` sums them into R1, R2 and the totals. Most
  decision steps need none, and then the kernel finishes the step itself.

The constants come from the config through ``constants`` (``Simulation.__init__`` calls it
once); the offsets ``C_*`` and ``I_*`` name their places in the two packed arrays (one
array argument is cheaper to pass than thirty scalars).
"""

from __future__ import annotations

import numba
import numpy as np

from hybridlane.config import Config
from hybridlane.sim.actions import PROJECTION_TOLERANCE, parameter_bounds
from hybridlane.sim.kinematics import speed_bounds
from hybridlane.sim.observation import OBSERVATION_SIZE, normalisation_scale, sentinel_table
from hybridlane.sim.rewards import (
    TERM_NAMES, car_following_bound, inverse_ttc_thresholds, lane_keeping_ceiling, lane_keeping_slope, weight_vector,
)

NUM_TERMS = len(TERM_NAMES)
NUM_ROLES = 4
NUM_FEATURES = 5  # dx, dy, dvx, dvy, dn per role (observation.py)
NUM_LANE_SLOTS = 3  # lanes are indexed 1, 2 (slot 0 unused), as in sentinel_table and the lane centres

# float constants (``constants``), one packed array ``cf``
(C_DT, C_HALF_DT2, C_LOW_X, C_LOW_Y, C_HIGH_X, C_HIGH_Y, C_LANE_WIDTH, C_ROAD_WIDTH, C_HALF_WIDTH,
 C_VEHICLE_WIDTH, C_VEHICLE_LENGTH, C_TTC_CAP, C_SECTION_LENGTH, C_FREE_FLOW, C_DELTA_1, C_DELTA_2, C_DELTA_3,
 C_FLOOR, C_BOUND, C_TAU, C_STANDSTILL, C_R5_MAGNITUDE, C_VX_MAX, C_TERMINAL_PENALTY, C_TIME_LIMIT, C_OUT_SCALE,
 C_PROJECTION_TOLERANCE, C_TTC_THRESHOLD, C_TTC_DELTA_1, C_TTC_DELTA_2, C_R4_CEILING, C_TIME_GAP_TOLERANCE,
 C_TIME_GAP_CAP, C_R4_SLOPE, C_TIME_GAP_WINDOW, C_TIME_GAP_PROGRESS) = range(36)
C_CENTRES = 36  # [3] Eq. 8's centre of lane n at C_CENTRES + n
C_SENTINELS = C_CENTRES + NUM_LANE_SLOTS  # [5, 4, 3] sentinel_table
C_SCALE = C_SENTINELS + NUM_FEATURES * NUM_ROLES * NUM_LANE_SLOTS  # [24] normalisation divisors
C_WEIGHTS = C_SCALE + OBSERVATION_SIZE  # [NUM_TERMS]
C_ACTION_LOW = C_WEIGHTS + NUM_TERMS  # [3, 2] Table 1
C_ACTION_HIGH = C_ACTION_LOW + 6
C_SIZE = C_ACTION_HIGH + 6

# integer constants, one packed array ``ci``
I_DECISION_STEPS, I_TIE_PREVIOUS, I_SIGN_FORM, I_SECTION_TERMINATES, I_NORMALIZE, I_NUM_WEIGHTED, I_NUM_PROFILED = (
    range(7))
I_WEIGHTED = 7  # [I_NUM_WEIGHTED] the rows of the weighted total, in order
I_PROFILED = I_WEIGHTED + NUM_TERMS  # [I_NUM_PROFILED] scenario 4's profiled vehicles

# rows of the per-step output arrays (``Simulation`` makes views of them)
F_REWARD, F_TOTAL, F_PENALTY, F_TERMS = 0, 1, 2, 3  # fo [F_SIZE, E]; terms [NUM_TERMS, E] from F_TERMS
F_APPLIED = F_TERMS + NUM_TERMS  # [2, E] applied (a_x, a_y)
F_SIZE = F_APPLIED + 2
B_TERMINATED, B_TRUNCATED, B_COLLISION, B_BOUNDARY, B_END, B_TIME_LIMIT, B_PROJECTED = range(7)  # bo [7, E]
B_SIZE = 7
O_IDEAL, O_SUBSTEPS, O_ROLES = 0, 1, 2  # io [O_LANES + N, E]; roles [4, E] from O_ROLES
O_LANES = O_ROLES + NUM_ROLES  # [N, E]
LOG_ARGS_PER_STEP = 2 * NUM_ROLES + 2  # at most: (|dx|, |dy|) ratios of four roles, two road edges
MASK_EDGE = 1 << NUM_ROLES  # lmask bits 0-3: R1's roles; bit 4: the upper edge, bit 5: the lower edge


def constants(cfg: Config, profiled: np.ndarray, weighted_rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The packed float (``cf``) and integer (``ci``) constants of the kernels, from the config."""
    road, dyn, rc = cfg.road, cfg.dynamics, cfg.reward
    cf = np.zeros(C_SIZE)
    low, high = speed_bounds(dyn)
    cf[C_DT], cf[C_HALF_DT2] = dyn.dt, 0.5 * dyn.dt * dyn.dt
    cf[C_LOW_X], cf[C_LOW_Y], cf[C_HIGH_X], cf[C_HIGH_Y] = low[0], low[1], high[0], high[1]
    cf[C_LANE_WIDTH], cf[C_ROAD_WIDTH] = road.lane_width, 2.0 * road.lane_width
    cf[C_HALF_WIDTH], cf[C_VEHICLE_WIDTH], cf[C_VEHICLE_LENGTH] = 0.5 * road.vehicle_width, road.vehicle_width, road.vehicle_length
    cf[C_TTC_CAP], cf[C_SECTION_LENGTH], cf[C_FREE_FLOW] = 1.0 / dyn.dt, road.section_length, road.free_flow_speed
    cf[C_DELTA_1], cf[C_DELTA_2], cf[C_DELTA_3] = rc.delta_1, rc.delta_2, rc.delta_3
    cf[C_FLOOR], cf[C_TAU], cf[C_STANDSTILL] = 2.0**rc.bound, rc.tau, rc.standstill_distance
    cf[C_BOUND] = car_following_bound(rc)  # R3's floor
    cf[C_R5_MAGNITUDE], cf[C_VX_MAX] = abs(rc.bound), dyn.lateral_speed_max
    cf[C_TERMINAL_PENALTY], cf[C_TIME_LIMIT] = rc.terminal_penalty, cfg.episode.max_time - 1e-9
    cf[C_OUT_SCALE] = rc.training_scale if rc.scale_output else 1.0
    cf[C_PROJECTION_TOLERANCE] = PROJECTION_TOLERANCE
    cf[C_TTC_THRESHOLD] = rc.inverse_ttc_threshold
    cf[C_TTC_DELTA_1], cf[C_TTC_DELTA_2] = inverse_ttc_thresholds(rc)
    cf[C_R4_CEILING], cf[C_R4_SLOPE] = lane_keeping_ceiling(rc), lane_keeping_slope(rc)
    cf[C_TIME_GAP_TOLERANCE], cf[C_TIME_GAP_CAP] = rc.time_gap_tolerance, rc.time_gap_cap
    cf[C_TIME_GAP_WINDOW], cf[C_TIME_GAP_PROGRESS] = rc.time_gap_window, rc.time_gap_progress
    cf[C_CENTRES:C_SENTINELS] = (np.arange(NUM_LANE_SLOTS) - 0.5) * road.lane_width
    cf[C_SENTINELS:C_SCALE] = sentinel_table(cfg).ravel()
    cf[C_SCALE:C_WEIGHTS] = normalisation_scale(cfg)
    cf[C_WEIGHTS:C_ACTION_LOW] = weight_vector(cfg)
    a_low, a_high = parameter_bounds(dyn)
    cf[C_ACTION_LOW:C_ACTION_HIGH], cf[C_ACTION_HIGH:C_SIZE] = a_low.ravel(), a_high.ravel()
    ci = np.zeros(I_PROFILED + len(profiled), np.int64)
    ci[I_DECISION_STEPS], ci[I_TIE_PREVIOUS] = dyn.decision_steps, rc.ideal_lane_tie != "current"
    ci[I_SIGN_FORM], ci[I_SECTION_TERMINATES] = rc.lane_changing_form == "sign", cfg.episode.end_of_section == "terminated"
    ci[I_NORMALIZE], ci[I_NUM_WEIGHTED], ci[I_NUM_PROFILED] = cfg.observation.normalize, len(weighted_rows), len(profiled)
    ci[I_WEIGHTED:I_WEIGHTED + len(weighted_rows)] = weighted_rows
    ci[I_PROFILED:] = profiled
    return cf, ci


_jit = numba.njit(cache=True, fastmath=False, nogil=True)
_jit_inline = numba.njit(cache=True, fastmath=False, nogil=True, inline="always")


@_jit_inline
def _max(a, b):
    """np.maximum on finite values."""
    return a if a >= b else b


@_jit_inline
def _min(a, b):
    """np.minimum on finite values."""
    return a if a <= b else b


@_jit_inline
def _sign(a):
    """np.sign."""
    if a > 0.0:
        return 1.0
    if a < 0.0:
        return -1.0
    return 0.0 if a == 0.0 else a


@_jit_inline
def _perceive(data, e, previous, use_previous, cf, rows, lanes, roles, found, best, who):
    """Eq. 5, the roles V1..V4, Eq. 7 and the 24 rows of S1, S2 of environment ``e`` of ``data`` [6, N, E]
    (as ``Simulation._perceive``): lanes [N, E] and roles [4, E] written in place, the rows into ``rows`` [24],
    ``found`` [4]; ``best``/``who`` [4] are scratch. Returns (ideal lane, x_0 - p_c*, collision)."""
    n = data.shape[1]
    lane_width = cf[C_LANE_WIDTH]
    for j in range(n):
        lanes[j, e] = 2 if data[0, j, e] >= lane_width else 1  # Eq. 5
    x0, y0, vx0, vy0 = data[0, 0, e], data[1, 0, e], data[2, 0, e], data[3, 0, e]
    lane0 = lanes[0, e]
    for r in range(NUM_ROLES):
        best[r] = np.inf
        who[r] = 1  # a missing role reads a real vehicle (then replaced by its sentinel)
    width, length = cf[C_VEHICLE_WIDTH], cf[C_VEHICLE_LENGTH]
    collision = False
    for j in range(1, n):
        dx = data[0, j, e] - x0
        dy = data[1, j, e] - y0
        gap = abs(dy)
        if abs(dx) < width and gap < length:
            collision = True
        role = (2 if lanes[j, e] != lane0 else 0) + (1 if dy <= 0.0 else 0)
        if gap < best[role]:  # strict: ties go to the lowest vehicle index
            best[role] = gap
            who[role] = j
    for r in range(NUM_ROLES):
        found[r] = best[r] < np.inf
        roles[r, e] = who[r] if found[r] else -1
        base = NUM_FEATURES * r
        if found[r]:
            j = who[r]
            rows[base] = x0 - data[0, j, e]
            rows[base + 1] = y0 - data[1, j, e]
            rows[base + 2] = vx0 - data[2, j, e]
            rows[base + 3] = vy0 - data[3, j, e]
            rows[base + 4] = lane0 - lanes[j, e]
        else:
            s = C_SENTINELS + r * NUM_LANE_SLOTS + lane0  # sentinel_table[f, r, lane0]
            step = NUM_ROLES * NUM_LANE_SLOTS
            rows[base] = cf[s] + x0
            rows[base + 1] = cf[s + step]
            rows[base + 2] = cf[s + 2 * step] + vx0
            rows[base + 3] = cf[s + 3 * step]
            rows[base + 4] = cf[s + 4 * step]
    v_f = cf[C_FREE_FLOW]
    v1 = data[3, who[0], e] if found[0] else v_f
    v3 = data[3, who[2], e] if found[2] else v_f
    target = 3 - lane0 if v3 > v1 else lane0  # Eq. 7
    if use_previous and v3 == v1:
        target = previous
    offset = x0 - cf[C_CENTRES + target]
    rows[20] = x0
    rows[21] = cf[C_ROAD_WIDTH] - x0
    rows[22] = abs(offset)
    rows[23] = lane0 - target
    return target, offset, collision


@_jit_inline
def _write_obs(rows, obs, e, cf, normalize):
    for f in range(OBSERVATION_SIZE):
        obs[e, f] = np.float32(rows[f] / cf[C_SCALE + f]) if normalize else np.float32(rows[f])


@_jit
def perceive_kernel(data, cf, ci, obs, lanes, target, roles):
    """A reset's look at the road (no previous ideal lane): obs [E, 24], lanes [N, E], target [E], roles [4, E]."""
    rows = np.empty(OBSERVATION_SIZE)
    found = np.empty(NUM_ROLES, np.bool_)
    best, who = np.empty(NUM_ROLES), np.empty(NUM_ROLES, np.int64)
    normalize = ci[I_NORMALIZE] != 0
    for e in range(data.shape[2]):
        target[e] = _perceive(data, e, 0, False, cf, rows, lanes, roles, found, best, who)[0]
        _write_obs(rows, obs, e, cf, normalize)


@_jit_inline
def _finish(e, fo, bo, cf, ci, t):
    """Terminated/truncated, the terminal penalty and the weighted total (Eq. 19) of environment ``e``."""
    failed = bo[B_COLLISION, e] or bo[B_BOUNDARY, e]
    ended = failed or bo[B_END, e]
    time_limit = t[e] >= cf[C_TIME_LIMIT]
    if ci[I_SECTION_TERMINATES]:
        terminated = ended
        truncated = not ended and time_limit
    else:
        terminated = failed
        truncated = not failed and (bo[B_END, e] or time_limit)
    bo[B_TERMINATED, e], bo[B_TRUNCATED, e] = terminated, truncated
    bo[B_TIME_LIMIT, e] = time_limit and not terminated
    penalty = (1.0 if failed else 0.0) * cf[C_TERMINAL_PENALTY]
    row = ci[I_WEIGHTED]
    total = fo[F_TERMS + row, e] * cf[C_WEIGHTS + row]
    for w in range(1, ci[I_NUM_WEIGHTED]):
        row = ci[I_WEIGHTED + w]
        total += fo[F_TERMS + row, e] * cf[C_WEIGHTS + row]
    total += penalty
    fo[F_PENALTY, e], fo[F_TOTAL, e], fo[F_REWARD, e] = penalty, total, total * cf[C_OUT_SCALE]


@_jit
def step_kernel(data, t, k, params, profile_accel, previous, cf, ci, record, obs, fo, bo, io, lg, lmask,
                h_data, h_t, h_lane, h_ideal):
    """One decision step of every environment, in place on ``data`` [6, N, E] and ``t`` [E].

    ``k`` [E] and ``params`` [E, 2] are the action, ``profile_accel`` [decision_steps, E] scenario 4's
    profile at the physics steps' times (unread without profiled vehicles), ``previous`` [E] the ideal
    lanes before the step. Writes ``obs`` [E, 24], ``fo``/``bo``/``io`` (rows ``F_*``, ``B_*``, ``O_*``),
    the log arguments ``lg`` and their mask ``lmask`` [decision_steps, E], and where ``record`` the
    history ``h_data`` [S, 6, E, N], ``h_t`` [S, E], ``h_lane`` [S, E, N], ``h_ideal`` [S, E].
    Returns (physics steps simulated, the longest over environments; log arguments stored).
    """
    n, num_envs = data.shape[1], data.shape[2]
    steps = ci[I_DECISION_STEPS]
    use_previous = ci[I_TIE_PREVIOUS] != 0
    sign_form = ci[I_SIGN_FORM] != 0
    normalize = ci[I_NORMALIZE] != 0
    num_profiled = ci[I_NUM_PROFILED]
    dt, half_dt2 = cf[C_DT], cf[C_HALF_DT2]
    low_x, low_y, high_x, high_y = cf[C_LOW_X], cf[C_LOW_Y], cf[C_HIGH_X], cf[C_HIGH_Y]
    delta_1, delta_2, delta_3, floor = cf[C_DELTA_1], cf[C_DELTA_2], cf[C_DELTA_3], cf[C_FLOOR]
    half_width, road_width, section_length = cf[C_HALF_WIDTH], cf[C_ROAD_WIDTH], cf[C_SECTION_LENGTH]
    v_f, tau, standstill, bound = cf[C_FREE_FLOW], cf[C_TAU], cf[C_STANDSTILL], cf[C_BOUND]
    r4_ceiling, r4_slope = cf[C_R4_CEILING], cf[C_R4_SLOPE]
    vehicle_width, cap, vx_max, magnitude = cf[C_VEHICLE_WIDTH], cf[C_TTC_CAP], cf[C_VX_MAX], cf[C_R5_MAGNITUDE]
    ttc_threshold, ttc_delta_1, ttc_delta_2 = cf[C_TTC_THRESHOLD], cf[C_TTC_DELTA_1], cf[C_TTC_DELTA_2]
    time_gap_tolerance, time_gap_cap, time_gap_window = cf[C_TIME_GAP_TOLERANCE], cf[C_TIME_GAP_CAP], cf[C_TIME_GAP_WINDOW]
    time_gap_progress = cf[C_TIME_GAP_PROGRESS]
    rows = np.empty(OBSERVATION_SIZE)
    found = np.empty(NUM_ROLES, np.bool_)
    best, who = np.empty(NUM_ROLES), np.empty(NUM_ROLES, np.int64)
    lanes, roles = io[O_LANES:], io[O_ROLES:O_LANES]
    req = np.zeros((2, n))  # requested (a_x, a_y) of each vehicle
    rate = np.empty(2 * NUM_ROLES)
    sub = np.empty(NUM_TERMS)
    n_sub = 0
    n_log = 0
    for e in range(num_envs):
        # Table 1's projection (project_action)
        kk = k[e]
        projected = False
        for c in range(2):
            p = params[e, c]
            a = _min(_max(p, cf[C_ACTION_LOW + 2 * kk + c]), cf[C_ACTION_HIGH + 2 * kk + c])
            fo[F_APPLIED + c, e] = a
            req[c, 0] = a
            if abs(a - p) > cf[C_PROJECTION_TOLERANCE]:
                projected = True
        bo[B_PROJECTED, e] = projected
        target = previous[e]
        coll = bound_exit = end = False
        steps_done = steps
        for i in range(steps):
            # traffic (ScriptedTraffic): zero but the ego's action and the profiled leaders' a_y
            for q in range(num_profiled):
                req[1, ci[I_PROFILED + q]] = profile_accel[i, e]
            # integrate_rows (Eq. 3-4 with the speed bounds)
            for c in range(2):
                low, high = (low_x, high_x) if c == 0 else (low_y, high_y)
                for j in range(n):
                    speed = data[2 + c, j, e]
                    a = _max(req[c, j], (low - speed) / dt)
                    a = _min(a, (high - speed) / dt)
                    data[4 + c, j, e] = a
                    data[c, j, e] += speed * dt + a * half_dt2  # Eq. 4
                    data[2 + c, j, e] = speed + a * dt  # Eq. 3
            t[e] += dt
            target, offset, collision = _perceive(data, e, target, use_previous, cf, rows, lanes, roles, found,
                                                  best, who)
            x0, vx0, vy0 = data[0, 0, e], data[2, 0, e], data[3, 0, e]
            # R1's and R2's log arguments (their logs are taken by the caller)
            bits = 0
            for r in range(NUM_ROLES):
                adx, ady = abs(rows[NUM_FEATURES * r]), abs(rows[NUM_FEATURES * r + 1])
                if adx < delta_1 and ady < delta_2 and found[r]:
                    bits |= 1 << r
                    lg[n_log] = _max(adx / delta_1, floor)
                    lg[n_log + 1] = _max(ady / delta_2, floor)
                    n_log += 2
                # inverse TTC: closing speeds over the gaps (inverse_ttc_rows)
                lateral = ady < ttc_delta_2 and found[r] and adx >= vehicle_width
                closing = -(_sign(rows[NUM_FEATURES * r]) * rows[NUM_FEATURES * r + 2]) * (1.0 if lateral else 0.0)
                rate[r] = closing / adx if closing > 0.0 else 0.0
                along = adx < ttc_delta_1 and found[r]
                closing = -(_sign(rows[NUM_FEATURES * r + 1]) * rows[NUM_FEATURES * r + 3]) * (1.0 if along else 0.0)
                rate[NUM_ROLES + r] = closing / ady if closing > 0.0 else 0.0
            for edge in range(2):
                if rows[20 + edge] < delta_3:
                    bits |= MASK_EDGE << edge
                    lg[n_log] = _max(rows[20 + edge] / delta_3, floor)
                    n_log += 1
            lmask[i, e] = bits
            worst = rate[0]
            for q in range(1, 2 * NUM_ROLES):
                worst = _max(worst, rate[q])
            # R3 (desired_speed_rows, car_following_rows)
            gap = abs(rows[1])
            following = _max(0.0, (gap - standstill) / tau)
            err = (following if gap < tau * v_f + standstill and found[0] else v_f) - vy0
            err = -(err * err)
            sub[0] = 0.0
            sub[1] = 0.0
            sub[2] = _max(bound, err)
            sub[3] = -min(abs(offset) * (abs(offset) + r4_slope), r4_ceiling)  # R4
            towards = vx0 * (target - lanes[0, e])  # R5
            if sign_form:
                towards = _sign(towards)
            else:
                towards = _min(_max(towards / vx_max, -1.0), 1.0)
            sub[4] = magnitude * towards
            ax0, ay0 = data[4, 0, e], data[5, 0, e]
            sub[5] = -(ax0 * ax0 + ay0 * ay0)  # comfort
            sub[6] = _min(vy0, v_f) / v_f  # efficiency
            sub[7] = -_max(_min(worst, cap) - ttc_threshold, 0.0)  # inverse TTC, less its threshold
            # time gap (time_gap_rows): the hinge on |T / tau - 1| to the ideal lane's leader, V1 in it, else V3
            lead = 0 if lanes[0, e] == target else 2
            in_window = True
            if time_gap_window > 0.0:  # time_left_rows: the least (L - y_j) / v_y,j over the forward-moving
                left = np.inf
                for j in range(n):
                    if data[3, j, e] > 0.0:
                        left = _min(left, (section_length - data[1, j, e]) / data[3, j, e])
                in_window = left <= time_gap_window
            if found[lead] and in_window:
                lead_gap = abs(rows[NUM_FEATURES * lead + 1])
                gap_err = _min(_max(abs((lead_gap - standstill) / (tau * vy0) - 1.0) - time_gap_tolerance, 0.0),
                               time_gap_cap) if vy0 > 0.0 else time_gap_cap
                sub[8] = -gap_err
            else:
                sub[8] = 0.0
            if time_gap_progress > 0.0 and found[lead] and vy0 > 0.0:  # time_gap_progress_rows, every step
                headway = abs(rows[NUM_FEATURES * lead + 1]) - standstill
                rel = headway / (tau * vy0) - 1.0
                beyond = abs(rel) - time_gap_tolerance
                if 0.0 < beyond < time_gap_cap:
                    de_dt = (-rows[NUM_FEATURES * lead + 3] * vy0 - headway * ay0) / (tau * vy0 * vy0)
                    sub[8] -= time_gap_progress * dt * _sign(rel) * de_dt
            for q in range(NUM_TERMS):
                fo[F_TERMS + q, e] = sub[q] if i == 0 else fo[F_TERMS + q, e] + sub[q]
            # events
            coll = coll or collision
            bound_exit = bound_exit or x0 < half_width or x0 + half_width > road_width
            for j in range(n):
                if data[1, j, e] >= section_length:
                    end = True
            if record:
                _record(data, t, io, e, i, target, h_data, h_t, h_lane, h_ideal)
            if coll or bound_exit or end:
                steps_done = i + 1
                break
        io[O_IDEAL, e] = target
        io[O_SUBSTEPS, e] = steps_done
        bo[B_COLLISION, e], bo[B_BOUNDARY, e], bo[B_END, e] = coll, bound_exit, end
        n_sub = max(n_sub, steps_done)
        _write_obs(rows, obs, e, cf, normalize)
    if record:  # ended environments stay frozen in the rest of the history
        for e in range(num_envs):
            for i in range(io[O_SUBSTEPS, e], n_sub):
                _record(data, t, io, e, i, io[O_IDEAL, e], h_data, h_t, h_lane, h_ideal)
    if n_log == 0:
        for e in range(num_envs):
            _finish(e, fo, bo, cf, ci, t)
    return n_sub, n_log


@_jit_inline
def _record(data, t, io, e, i, target, h_data, h_t, h_lane, h_ideal):
    for c in range(6):
        for j in range(data.shape[1]):
            h_data[i, c, e, j] = data[c, j, e]
    for j in range(data.shape[1]):
        h_lane[i, e, j] = io[O_LANES + j, e]
    h_t[i, e] = t[e]
    h_ideal[i, e] = target


@_jit
def finish_log_terms(lg, lmask, cf, ci, fo, bo, io, t):
    """R1 and R2 from their logs ``lg`` (the kernel's arguments after ``np.log2``), then the totals."""
    p = 0
    for e in range(fo.shape[1]):
        r1_total = r2_total = 0.0
        for i in range(io[O_SUBSTEPS, e]):
            bits = lmask[i, e]
            r1 = 0.0
            for r in range(NUM_ROLES):
                if bits & (1 << r):
                    r1 += lg[p + 1] + lg[p]  # log2 |dy| ratio + log2 |dx| ratio, as safety_vehicles_rows
                    p += 2
            r2 = 0.0
            for edge in range(2):  # the lower edge last, as safety_boundary_rows
                if bits & (MASK_EDGE << edge):
                    r2 = lg[p]
                    p += 1
            r1_total = r1 if i == 0 else r1_total + r1
            r2_total = r2 if i == 0 else r2_total + r2
        fo[F_TERMS, e], fo[F_TERMS + 1, e] = r1_total, r2_total
        _finish(e, fo, bo, cf, ci, t)


# -- the safety filter (sim/shield.py), compiled ------------------------------------------------
@_jit
def _shield_slack(theta, gap, closing, taus, dens):
    """InverseTTCShield._slack for one pair: the smallest bound over the decision's physics steps."""
    best = np.inf
    for j in range(taus.shape[0]):
        v = (theta * (gap - closing * taus[j]) - closing) / dens[j]
        if v < best:
            best = v
    return best


@_jit
def shield_kernel(k, applied, data, theta, taus, dens, lon_reach, lat_reach, width, ax_bound, ay_bound, eps,
                  k_out, out, shielded):
    """``InverseTTCShield.__call__`` with loops: k [E], applied [E, 2], data [6, N, E] -> k_out, out, shielded."""
    n_env, n_veh = applied.shape[0], data.shape[1]
    for e in range(n_env):
        cap, upper, lower = np.inf, np.inf, -np.inf
        for i in range(1, n_veh):
            dx = data[0, 0, e] - data[0, i, e]
            dy = data[1, 0, e] - data[1, i, e]
            if dy < 0 and abs(dx) < lon_reach:
                c = data[5, i, e] + _shield_slack(theta, -dy, data[3, 0, e] - data[3, i, e], taus, dens)
                if c < cap:
                    cap = c
            if abs(dy) < lat_reach and abs(dx) >= width:
                closing = -np.sign(dx) * (data[2, 0, e] - data[2, i, e])
                gain = _shield_slack(theta, abs(dx), closing, taus, dens)
                if dx < 0:
                    u = data[4, i, e] + gain
                    if u < upper:
                        upper = u
                elif dx > 0:
                    lo = data[4, i, e] - gain
                    if lo > lower:
                        lower = lo
        ay = min(applied[e, 1], cap)
        out[e, 1] = min(max(ay, -ay_bound), ay_bound)
        ax = min(max(applied[e, 0], lower), upper)
        out[e, 0] = min(max(ax, -ax_bound), ax_bound)
        shielded[e] = out[e, 0] != applied[e, 0] or out[e, 1] != applied[e, 1]
        if out[e, 0] != applied[e, 0]:
            k_out[e] = 2 if out[e, 0] > eps else (0 if out[e, 0] < -eps else 1)
        else:
            k_out[e] = k[e]


def shield(sh, k: np.ndarray, applied: np.ndarray, data: np.ndarray):
    """``sh(k, applied, data)`` (an ``InverseTTCShield``) on the compiled kernel, bit for bit."""
    e = applied.shape[0]
    k_out, out, shielded = np.empty(e, np.int64), np.empty((e, 2)), np.empty(e, bool)
    shield_kernel(np.ascontiguousarray(k, np.int64), np.ascontiguousarray(applied, np.float64), data, sh.theta,
                  sh.taus, sh.dens, sh.lon_reach, sh.lat_reach, sh.width, sh.ax_bound, sh.ay_bound, sh.eps,
                  k_out, out, shielded)
    return k_out, out, shielded
