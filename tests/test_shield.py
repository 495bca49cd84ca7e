"""The inverse-TTC safety filter (sim/shield.py, ``dynamics.shield_inverse_ttc``): its bounds by hand,
and in the simulation, Eq. 30's ratio at the end of every decision it shields."""

from __future__ import annotations

import numpy as np
import pytest

from hybridlane.config import load_config
from hybridlane.envs import LaneChangeEnv, LaneChangeVectorEnv
from hybridlane.sim.actions import CHANGE_LEFT, CHANGE_RIGHT, KEEP_LANE
from hybridlane.sim.shield import InverseTTCShield

THETA = 0.1  # 1/s
H = 0.5  # s: default's decision (5 x 0.1 s)


def _shield(**dynamics):
    cfg = load_config({"dynamics": {"shield_inverse_ttc": THETA, **dynamics}}, "default")
    assert cfg.dynamics.dt * cfg.dynamics.decision_steps == pytest.approx(H)
    return InverseTTCShield(cfg)


def _data(ego, other):
    """Component-major state [6, 2, 1] of the ego and one other vehicle: (x, y, vx, vy, ax, ay) each."""
    return np.array([ego, other], float).T[:, :, None]


def test_the_longitudinal_cap_by_hand():
    # Same lane, the other 30 m ahead, the ego 2 m/s faster. The cap on a_y binds at the decision's end:
    # (theta (g - s h) - s) / (h (1 + theta h / 2)) = (0.1 (30 - 1) - 2) / (0.5 x 1.025) = 1.75610 m/s^2
    # (at tau = 0.1 s it would be (0.1 (30 - 0.2) - 2) / (0.1 x 1.005) = 9.75 m/s^2).
    data = _data([1.875, 0.0, 0.0, 12.0, 0.0, 0.0], [1.875, 30.0, 0.0, 10.0, 0.0, 0.0])
    k, out, shielded = _shield()(np.array([KEEP_LANE]), np.array([[0.0, 3.0]]), data)
    assert out[0, 1] == pytest.approx(0.9 / 0.5125) and shielded[0] and k[0] == KEEP_LANE
    # Constant accelerations over the decision (Eq. 3-4): the ratio lands on theta.
    s_end = 2.0 + out[0, 1] * H
    g_end = 30.0 - 2.0 * H - 0.5 * out[0, 1] * H**2
    assert s_end / g_end == pytest.approx(THETA)
    # Below the cap nothing changes; a leader that accelerates raises the cap by its acceleration.
    k, out, shielded = _shield()(np.array([KEEP_LANE]), np.array([[0.0, 1.0]]), data)
    assert out[0, 1] == 1.0 and not shielded[0]
    data[5, 1] = 0.5
    _, out, _ = _shield()(np.array([KEEP_LANE]), np.array([[0.0, 3.0]]), data)
    assert out[0, 1] == pytest.approx(0.5 + 0.9 / 0.5125)


def test_a_car_beside_or_behind_sets_no_longitudinal_cap():
    beside = _data([1.875, 0.0, 0.0, 12.0, 0.0, 0.0], [5.625, 10.0, 0.0, 10.0, 0.0, 0.0])  # |dx| 3.75 > 2.8 + 0.3
    behind = _data([1.875, 0.0, 0.0, 10.0, 0.0, 0.0], [1.875, -10.0, 0.0, 15.0, 0.0, 0.0])  # closing from behind
    for data in (beside, behind):
        _, out, shielded = _shield()(np.array([KEEP_LANE]), np.array([[0.0, 3.0]]), data)
        assert out[0, 1] == 3.0 and not shielded[0]


def test_the_lateral_cap_by_hand_and_the_lane_decision_it_implies():
    # The ego drifts right towards a car in lane 2, 10 m ahead (|dy| < delta_2 + 2 m), |dx| = 3.75 m.
    # At 0.3 m/s (ratio 0.08) the cap binds at the decision's end:
    # a_x <= (0.1 (3.75 - 0.15) - 0.3) / 0.5125 = 0.11707 m/s^2 (and k = 2 stays).
    data = _data([1.875, 0.0, 0.3, 10.0, 0.0, 0.0], [5.625, 10.0, 0.0, 10.0, 0.0, 0.0])
    k, out, shielded = _shield()(np.array([CHANGE_RIGHT]), np.array([[0.2, 0.0]]), data)
    assert out[0, 0] == pytest.approx(0.06 / 0.5125) and shielded[0] and k[0] == CHANGE_RIGHT
    # At 0.38 m/s (ratio 0.101 > theta) it binds at the first physics step and turns the drift back:
    # (0.1 (3.75 - 0.038) - 0.38) / (0.1 x 1.005) = -0.08756 m/s^2.
    data[2, 0] = 0.38
    k, out, shielded = _shield()(np.array([CHANGE_RIGHT]), np.array([[0.2, 0.0]]), data)
    assert out[0, 0] == pytest.approx((0.1 * 3.712 - 0.38) / 0.1005) and shielded[0]
    assert k[0] == CHANGE_LEFT  # Table 1: a negative a_x belongs to k = 0, so no projection undoes it
    # Out of delta_2 + margin: no cap.
    data[1, 1] = 16.5
    k, out, shielded = _shield()(np.array([CHANGE_RIGHT]), np.array([[0.2, 0.0]]), data)
    assert out[0, 0] == 0.2 and k[0] == CHANGE_RIGHT and not shielded[0]


def test_a_cap_beyond_table_2_stops_at_its_bound():
    # Closing at 8 m/s from 20 m: the cap is far below -a_y^b, so the ego brakes at -3 m/s^2.
    data = _data([1.875, 0.0, 0.0, 18.0, 0.0, 0.0], [1.875, 20.0, 0.0, 10.0, 0.0, 0.0])
    _, out, _ = _shield()(np.array([KEEP_LANE]), np.array([[0.0, 1.0]]), data)
    assert out[0, 1] == -3.0


def test_under_braking_the_cap_binds_inside_the_decision():
    # Closing at 3 m/s from 28 m (ratio 0.107 > theta): the bound is tightest at the first physics step,
    # (0.1 (28 - 0.3) - 3) / (0.1 x 1.005) = -2.28856 m/s^2; at the decision's end it would be -0.68293.
    data = _data([1.875, 0.0, 0.0, 13.0, 0.0, 0.0], [1.875, 28.0, 0.0, 10.0, 0.0, 0.0])
    _, out, _ = _shield()(np.array([KEEP_LANE]), np.array([[0.0, 0.0]]), data)
    assert out[0, 1] == pytest.approx((0.1 * 27.7 - 3.0) / 0.1005)


def test_off_by_default():
    env = LaneChangeEnv(scenario=1, preset="default")
    env.reset(seed=0)
    assert env.cfg.dynamics.shield_inverse_ttc == 0
    _, _, _, _, info = env.step((KEEP_LANE, np.array([0.0, 3.0], np.float32)))
    assert "action_shielded" not in info


def _ratios(vehicles_start, vehicles_end, cfg):
    """Eq. 30's ratios at a decision's end to the cars the filter covered at its start: (lon, lat) [N - 1]."""
    rc, dyn, w = cfg.reward, cfg.dynamics, cfg.road.vehicle_width
    x0, y0 = vehicles_start["x"], vehicles_start["y"]
    x, y, vx, vy = (vehicles_end[key] for key in ("x", "y", "vx", "vy"))
    dx0, dy0 = x0[0] - x0[1:], y0[0] - y0[1:]
    dx, dy, dvx, dvy = x[0] - x[1:], y[0] - y[1:], vx[0] - vx[1:], vy[0] - vy[1:]
    ahead = (dy0 < 0) & (np.abs(dx0) < rc.delta_1 + dyn.shield_delta_1_margin)
    beside = (np.abs(dy0) < rc.delta_2 + dyn.shield_delta_2_margin) & (np.abs(dx0) >= w)
    lon = np.where(ahead, dvy / np.abs(dy), 0.0)
    lat = np.where(beside, -np.sign(dx) * dvx / np.maximum(np.abs(dx), w), 0.0)
    return lon, lat


@pytest.mark.parametrize("scenario", [1, 2, 3])  # traffic at constant speed: the filter's prediction is exact
def test_every_shielded_decision_ends_at_most_at_theta(scenario):
    cfg = load_config({"dynamics": {"shield_inverse_ttc": THETA}}, "default")
    env = LaneChangeEnv(scenario=scenario, config=cfg)
    rng = np.random.default_rng(scenario)
    _, info = env.reset(seed=scenario, options={"perturb": True})
    dyn = cfg.dynamics
    checked = shielded = 0
    for _ in range(300):
        start = {key: np.asarray(env.sim.state.data[i, :, 0]) for i, key in enumerate(("x", "y", "vx", "vy"))}
        lon0, lat0 = _ratios(start, start, cfg)
        k = int(rng.integers(0, 3))
        action = (k, np.array([rng.uniform(-0.3, 0.3), rng.uniform(-1.0, 3.0)], np.float32))
        _, _, terminated, truncated, info = env.step(action)
        # Eq. 30 at every physics step of the decision (the last one may end it early)
        ax, ay = info["applied_action"]
        shielded += info["action_shielded"]
        v = info["vehicles"]
        for j in range(len(v["t"])):
            lon, lat = _ratios(start, {key: v[key][j] for key in ("x", "y", "vx", "vy")}, cfg)
            # Where the filter could keep its bound (Table 2's range, the speed bounds not reached), it did.
            if lon0.max() <= THETA and ay > -dyn.longitudinal_accel_bound + 1e-9 and v["vy"][j][0] > 0:
                assert lon.max() <= THETA * (1 + 1e-9), (j, lon, info["applied_action"])
                checked += 1
            if (lat0.max() <= THETA and abs(ax) < dyn.lateral_accel_bound - 1e-9
                    and abs(v["vx"][j][0]) < dyn.lateral_speed_max):
                assert lat.max() <= THETA * (1 + 1e-9), (j, lat, info["applied_action"])
        if terminated or truncated:
            env.reset(seed=int(rng.integers(1 << 30)), options={"perturb": True})
    assert checked > 500 and shielded > 10


def test_the_vector_env_reports_what_the_filter_changed():
    vec = LaneChangeVectorEnv(3, scenario=1, config={"dynamics": {"shield_inverse_ttc": THETA}}, preset="default")
    vec.reset(seed=0)
    k = np.full(3, KEEP_LANE)
    _, _, _, _, info = vec.step((k, np.tile(np.array([0.0, 3.0], np.float32), (3, 1))))
    assert info["action_shielded"].shape == (3,) and info["action_shielded"].dtype == bool


def test_the_compiled_filter_is_the_numpy_one_bit_for_bit():
    fused = pytest.importorskip("hybridlane.sim.fused")
    sh = _shield()
    rng = np.random.default_rng(7)
    e, n = 500, 5
    data = np.empty((6, n, e))
    data[0] = rng.choice([1.875, 5.625], (n, e)) + rng.normal(0, 0.8, (n, e))  # x, m
    data[1] = rng.uniform(-40, 40, (n, e))  # y, m
    data[2] = rng.normal(0, 0.4, (n, e))  # vx, m/s
    data[3] = rng.uniform(0, 20, (n, e))  # vy, m/s
    data[4] = rng.normal(0, 0.1, (n, e))
    data[5] = rng.normal(0, 1, (n, e))
    k = rng.integers(0, 3, e)
    applied = np.column_stack((rng.uniform(-0.3, 0.3, e), rng.uniform(-3, 3, e)))
    want, got = sh(k, applied, data), fused.shield(sh, k, applied, data)
    for a, b in zip(want, got):
        np.testing.assert_array_equal(a, b)
    assert 50 < want[2].sum() < e  # the filter acted in some of them and not in all
