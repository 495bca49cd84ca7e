"""Property-based tests (issue 2): random actions keep every state, observation and reward
finite and within the bounds that docs/environment.md and sim/rewards.py document.

Hypothesis draws the seed, a perturbed or exact start, and a sequence of actions
(k in 0..2, a_x and a_y often outside Table 1's ranges, each held for a few decisions);
the env is stepped until the episode ends or the actions run out. Only the public
API is used (gym.make, step, the vector env, info keys); the expected values are
computed here from the config, not with the env's own helpers.
Deterministic (``derandomize``, no example database) so that CI is not flaky.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, event, example, given, settings
from hypothesis import strategies as st

import hybridlane
from hybridlane.envs import LaneChangeVectorEnv

PRESETS = ("paper", "default")
SCENARIOS = (1, 2, 3, 4)
# R1..R5 and our comfort term; any other term in info["reward_terms"] (efficiency) enters the weighted total too
TERMS = ("safety_vehicles", "safety_boundary", "car_following", "lane_keeping", "lane_changing", "comfort")
MAX_TIME = 100.0  # s simulated per example: past the section's end of every scenario when keeping the lane
HOLD = 0.5  # s: an action is held for a whole number of these
TOL = 1e-9

# No shrinking: an example is up to 1,000 steps, and shrinking a failure of that size can take
# minutes per test; the failing example is printed as found, and derandomize replays it.
deterministic = settings(max_examples=12, deadline=None, derandomize=True, database=None,
                         phases=(Phase.explicit, Phase.generate), suppress_health_check=[HealthCheck.too_slow])

# Parameters: mostly near Table 1's ranges (|a_x| <= 0.3, |a_y| <= 3), often beyond, sometimes huge.
a_x = st.one_of(st.floats(-0.5, 0.5), st.floats(-1e6, 1e6), st.sampled_from([-0.3, -0.01, 0.0, 0.01, 0.3]))
a_y = st.one_of(st.floats(-5.0, 5.0), st.floats(-1e6, 1e6), st.sampled_from([-3.0, 0.0, 3.0]))
held_action = st.tuples(st.integers(0, 2), a_x, a_y, st.integers(1, 15))  # (k, a_x, a_y, held for n x HOLD)
plans = st.lists(held_action, min_size=1, max_size=12)


def table_1(cfg, k: int) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) of (a_x, a_y) for decision k (Table 1, docs/environment.md)."""
    d = cfg.dynamics
    b, eps, by = d.lateral_accel_bound, d.keep_lane_tolerance, d.longitudinal_accel_bound
    lat = [(-b, -eps), (-eps, eps), (eps, b)][k]
    return np.array([lat[0], -by]), np.array([lat[1], by])


def expected_projection(cfg, k: np.ndarray, params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The applied (a_x, a_y) [E, 2] and whether each row was projected [E]."""
    bounds = [table_1(cfg, int(kk)) for kk in k]
    low, high = np.array([b[0] for b in bounds]), np.array([b[1] for b in bounds])
    applied = np.clip(params, low, high)
    return applied, np.any(np.abs(applied - params) > 1e-6, axis=-1)


def check_reward(cfg, reward, terms: dict, penalty, total, collision, boundary_exit, n_sub) -> None:
    """Reward terms within their documented bounds and the reward their weighted total.

    ``n_sub`` is the number of physics steps whose terms were summed (an upper bound in
    the vector env). Arrays or scalars.
    """
    rb, lane = cfg.reward.bound, cfg.road.lane_width
    d = cfg.dynamics
    assert set(TERMS) <= set(terms), terms.keys()
    for name, value in terms.items():
        assert np.all(np.isfinite(value)), (name, value)
    r = {name: np.asarray(value, float) for name, value in terms.items()}
    # R1: per risky role two bounded log terms, each in [R^b, 0); four roles at most
    assert np.all((8 * rb * n_sub - TOL <= r["safety_vehicles"]) & (r["safety_vehicles"] <= 0.0)), r
    # R2, R3: one bounded term each, in [R^b, 0]
    for name in ("safety_boundary", "car_following"):
        assert np.all((rb * n_sub - TOL <= r[name]) & (r[name] <= 0.0)), (name, r[name])
    # R4 = -(x_0 - p_c*)^2: the centre is on the road, so |x_0 - p_c*| < 2L while the body is
    assert np.all((-((2 * lane) ** 2) * n_sub <= r["lane_keeping"]) & (r["lane_keeping"] <= 0.0)), r
    # R5, sign form (both presets): +-|R^b| or 0 per physics step
    assert np.all(np.abs(r["lane_changing"]) <= abs(rb) * n_sub + TOL), r
    if cfg.reward.lane_changing_form == "sign":
        steps = r["lane_changing"] / abs(rb)
        assert np.allclose(steps, np.round(steps), atol=1e-9), r["lane_changing"]
    comfort_max = d.lateral_accel_bound**2 + d.longitudinal_accel_bound**2
    assert np.all((-comfort_max * n_sub - TOL <= r["comfort"]) & (r["comfort"] <= 0.0)), r
    if "efficiency" in r:  # min(v_y0, v_f) / v_f per physics step
        assert np.all((0.0 <= r["efficiency"]) & (r["efficiency"] <= n_sub + TOL)), r
    # penalty once on a collision or boundary exit; reward = weighted total (Eq. 19) + penalty
    ended_badly = np.asarray(collision) | np.asarray(boundary_exit)
    assert np.array_equal(penalty, np.where(ended_badly, cfg.reward.terminal_penalty, 0.0))
    weights = cfg.reward.weights
    weighted = sum(getattr(weights, name) * r[name] for name in r) + penalty  # each term has its weight
    assert np.allclose(total, weighted, rtol=1e-12, atol=1e-9), (total, weighted)
    scale = cfg.reward.training_scale if cfg.reward.scale_output else 1.0
    assert np.all(np.isfinite(reward)) and np.allclose(reward, np.asarray(total) * scale, rtol=1e-12, atol=1e-12)


def check_terms_from_state(cfg, terms: dict, veh: dict, neighbours: dict, ideal_lane: int) -> None:
    """R2..R5 of a decision of one physics step, from its state (Eq. 13-18 as docs/paper-to-code.md reads them)."""
    rc, lane_w = cfg.reward, cfg.road.lane_width
    x, y, vx, vy, lane = (veh[key][-1] for key in ("x", "y", "vx", "vy", "lane"))
    lower, upper = 2 * lane_w - x[0], x[0]
    near = lower if lower < rc.delta_3 else upper if upper < rc.delta_3 else None
    r2 = 0.0 if near is None else rc.bound if near <= 0 else max(np.log2(near / rc.delta_3), rc.bound)
    assert terms["safety_boundary"] == pytest.approx(r2, abs=1e-9)
    v_f, headway = cfg.road.free_flow_speed, rc.tau * cfg.road.free_flow_speed + rc.standstill_distance
    gap = abs(y[neighbours["V1"]] - y[0]) if neighbours["V1"] >= 0 else np.inf
    v_star = v_f if gap >= headway else max(0.0, (gap - rc.standstill_distance) / rc.tau)
    assert terms["car_following"] == pytest.approx(max(rc.bound, -((v_star - vy[0]) ** 2)), abs=1e-9)
    centre = (ideal_lane - 0.5) * lane_w
    assert terms["lane_keeping"] == pytest.approx(-((x[0] - centre) ** 2), abs=1e-9)
    if rc.lane_changing_form == "sign":
        assert terms["lane_changing"] == abs(rc.bound) * np.sign(vx[0] * (ideal_lane - lane[0]))
    if "efficiency" in terms:
        assert terms["efficiency"] == pytest.approx(min(vy[0], v_f) / v_f, abs=1e-12)


def check_ending(cfg, terminated, truncated, info) -> None:
    """terminated/truncated follow the events as the termination table says."""
    coll, bound, end, limit = (np.asarray(info[key]) for key in ("collision", "boundary_exit", "end_of_section",
                                                                  "time_limit"))
    if cfg.episode.end_of_section == "terminated":
        assert np.array_equal(terminated, coll | bound | end)
    else:
        assert np.array_equal(terminated, coll | bound)
        assert np.all(~end | terminated | truncated)
    assert np.array_equal(truncated & ~terminated, truncated)  # never both
    assert np.all(~limit | truncated)


def check_observation(space, obs) -> None:
    assert obs.dtype == np.float32 and np.all(np.isfinite(obs)), obs
    assert space.contains(obs), (obs, space.low, space.high)


def check_vehicles(cfg, veh: dict, prev: dict, k: int, applied: np.ndarray) -> None:
    """The raw state of one decision (rows = physics steps) against bounds, Table 1 and Eq. 3-4."""
    d, road = cfg.dynamics, cfg.road
    n = veh["t"].shape[0]
    assert 1 <= n <= d.decision_steps
    for key in ("t", "x", "y", "vx", "vy", "ax", "ay"):
        assert np.all(np.isfinite(veh[key])), key
    assert np.all(np.isin(veh["lane"], (1, 2)))
    assert np.all(np.abs(veh["vx"]) <= d.lateral_speed_max + TOL), veh["vx"]
    assert np.all((veh["vy"] >= d.longitudinal_speed_min - TOL) & (veh["vy"] <= d.longitudinal_speed_max + TOL))
    # the ego's accelerations: inside k's Table 1 box, limited only towards 0 by the speed bounds
    low, high = table_1(cfg, k)
    assert np.all((low - TOL <= applied) & (applied <= high + TOL)), (k, applied)
    for axis, key in enumerate(("ax", "ay")):
        a = veh[key][:, 0]
        assert np.all(a * applied[axis] >= -TOL) and np.all(np.abs(a) <= abs(applied[axis]) + TOL), (key, a, applied)
    # Eq. 3-4 from the previous physics step, every vehicle
    t = np.concatenate([prev["t"][-1:], veh["t"]])
    assert np.allclose(np.diff(t), d.dt, atol=1e-9)
    for pos, vel, acc in (("x", "vx", "ax"), ("y", "vy", "ay")):
        p0 = np.concatenate([prev[pos][-1:], veh[pos][:-1]])
        v0 = np.concatenate([prev[vel][-1:], veh[vel][:-1]])
        assert np.allclose(veh[vel], v0 + veh[acc] * d.dt, rtol=0, atol=1e-9), vel
        assert np.allclose(veh[pos], p0 + v0 * d.dt + 0.5 * veh[acc] * d.dt**2, rtol=0, atol=1e-9), pos
    # the lane is Eq. 5 of the centre
    assert np.array_equal(veh["lane"], 1 + (veh["x"] >= road.lane_width))


def check_observation_matches_state(cfg, obs, veh: dict, neighbours: dict, ideal_lane: int) -> None:
    """The observation describes the last recorded state (docs/environment.md, the 24 values)."""
    lane_w = cfg.road.lane_width
    x, y, vx, vy, lane = (veh[key][-1] for key in ("x", "y", "vx", "vy", "lane"))
    assert ideal_lane in (1, 2)
    road = obs[20:]
    assert road[0] == pytest.approx(x[0], abs=1e-4)  # dp_r = x_0
    assert road[1] == pytest.approx(2 * lane_w - x[0], abs=1e-4)  # dp_l = 2L - x_0
    assert road[2] == pytest.approx(abs(x[0] - (ideal_lane - 0.5) * lane_w), abs=1e-4)  # dp_c
    assert road[3] == lane[0] - ideal_lane  # dn_0
    for role_index, role in enumerate(("V1", "V2", "V3", "V4")):
        block = obs[5 * role_index: 5 * role_index + 5]
        i = neighbours[role]
        assert np.all(np.isin(block[4], (-1.0, 0.0, 1.0)))
        if i < 0:  # the sentinel: missing_gap ahead (leaders) or behind (followers)
            sign = -1.0 if role in ("V1", "V3") else 1.0
            assert block[1] == pytest.approx(sign * cfg.observation.missing_gap) and block[3] == 0.0
            continue
        own_lane = role in ("V1", "V2")
        assert (lane[i] == lane[0]) == own_lane
        assert (block[1] < 0) == (role in ("V1", "V3"))  # a leader is ahead, dy = y_0 - y_i < 0
        want = [x[0] - x[i], y[0] - y[i], vx[0] - vx[i], vy[0] - vy[i], lane[0] - lane[i]]
        assert block == pytest.approx(want, abs=1e-3), role


def check_events(cfg, info, veh: dict) -> None:
    """collision and boundary_exit as the termination table defines them, from the last state."""
    road = cfg.road
    x, y = veh["x"][-1], veh["y"][-1]
    overlap = (np.abs(x[1:] - x[0]) < road.vehicle_width) & (np.abs(y[1:] - y[0]) < road.vehicle_length)
    assert info["collision"] == bool(overlap.any())
    off_road = x[0] - road.vehicle_width / 2 < 0 or x[0] + road.vehicle_width / 2 > 2 * road.lane_width
    assert info["boundary_exit"] == off_road
    assert info["end_of_section"] == bool((y >= road.section_length).any())


def _ending(info) -> str:
    """How the example's episode ended (``--hypothesis-show-statistics`` counts them)."""
    return next((key for key in ("collision", "boundary_exit", "end_of_section", "time_limit") if info.get(key)),
                "running")


@pytest.mark.parametrize("preset", PRESETS)
@pytest.mark.parametrize("scenario", SCENARIOS)
@deterministic
@given(seed=st.integers(0, 2**31 - 1), perturb=st.booleans(), plan=plans)
@example(seed=0, perturb=False, plan=[(1, 0.0, 0.0, 400)])  # keep the lane to the section's end
def test_random_actions_keep_the_single_env_in_bounds(scenario, preset, seed, perturb, plan):
    env = gym.make(hybridlane.ENV_ID, scenario=scenario, preset=preset)
    cfg = env.unwrapped.cfg
    obs, info = env.reset(seed=seed, options={"perturb": perturb})
    check_observation(env.observation_space, obs)
    prev = info["vehicles"]
    decision = cfg.dynamics.dt * cfg.dynamics.decision_steps
    per_hold = max(1, round(HOLD / decision))
    actions = [(k, ax, ay) for k, ax, ay, hold in plan for _ in range(hold * per_hold)]
    actions = actions[: round(MAX_TIME / decision)]
    for k, ax, ay in actions:
        params = np.array([ax, ay])
        obs, reward, terminated, truncated, info = env.step((k, params))
        check_observation(env.observation_space, obs)
        applied, projected = expected_projection(cfg, np.array([k]), params[None])
        assert info["action_projected"] is bool(projected[0])
        assert info["applied_action"] == pytest.approx(applied[0], abs=1e-12)
        veh = info["vehicles"]
        check_vehicles(cfg, veh, prev, k, np.asarray(info["applied_action"]))
        n_sub = veh["t"].shape[0]
        assert info["time"] == pytest.approx(veh["t"][-1])
        assert n_sub == cfg.dynamics.decision_steps or terminated or truncated  # the rest is skipped only at the end
        check_reward(cfg, reward, info["reward_terms"], info["terminal_penalty"], info["reward_total"],
                     info["collision"], info["boundary_exit"], n_sub)
        ego = veh["ax"][:, 0] ** 2 + veh["ay"][:, 0] ** 2
        assert info["reward_terms"]["comfort"] == pytest.approx(-ego.sum(), abs=1e-9)
        if n_sub == 1:
            check_terms_from_state(cfg, info["reward_terms"], veh, info["neighbours"], info["ideal_lane"])
        check_ending(cfg, np.array(terminated), np.array(truncated), info)
        check_events(cfg, info, veh)
        check_observation_matches_state(cfg, obs, veh, info["neighbours"], info["ideal_lane"])
        if terminated or truncated:
            break
        prev = veh
    event(_ending(info))


@pytest.mark.parametrize("preset", PRESETS)
@deterministic
@given(scenario=st.sampled_from(SCENARIOS), seed=st.integers(0, 2**31 - 1), perturb=st.booleans(),
       plan=st.lists(st.tuples(st.lists(st.tuples(st.integers(0, 2), a_x, a_y), min_size=3, max_size=3),
                               st.integers(1, 15)), min_size=1, max_size=12))
def test_random_actions_keep_the_vector_env_in_bounds(preset, scenario, seed, perturb, plan):
    e = 3
    vec = LaneChangeVectorEnv(num_envs=e, scenario=scenario, preset=preset)
    cfg = vec.cfg
    obs, _ = vec.reset(seed=seed, options={"perturb": perturb})
    check_observation(vec.observation_space, obs)
    returns = np.zeros(e)
    per_hold = max(1, round(HOLD / (cfg.dynamics.dt * cfg.dynamics.decision_steps)))
    endings = 0
    for row in [row for row, hold in plan for _ in range(hold * per_hold)]:
        k = np.array([a[0] for a in row])
        params = np.array([[a[1], a[2]] for a in row])
        obs, reward, terminated, truncated, info = vec.step((k, params))
        check_observation(vec.observation_space, obs)
        assert np.array_equal(info["action_projected"], expected_projection(cfg, k, params)[1])
        check_reward(cfg, reward, info["reward_terms"], info["terminal_penalty"], info["reward_total"],
                     info["collision"], info["boundary_exit"], cfg.dynamics.decision_steps)
        check_ending(cfg, terminated, truncated, info)
        assert np.all(np.isin(info["ideal_lane"], (1, 2)))
        returns += info["reward_total"]
        done = terminated | truncated
        assert ("final_obs" in info) == bool(done.any())
        if done.any():
            assert np.array_equal(info["_final_obs"], done)
            check_observation(vec.observation_space, info["final_obs"])
            assert np.allclose(info["episode_return"], np.where(done, returns, 0.0), rtol=1e-12, atol=1e-6)
            returns[done] = 0.0
            endings += int(done.sum())
    event(f"episodes ended: {min(endings, 3)}{'+' if endings >= 3 else ''}")
