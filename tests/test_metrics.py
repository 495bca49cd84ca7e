"""Metrics on synthetic trajectories with answers known by hand."""

import numpy as np
import pytest

from hybridlane.config import preset
from hybridlane.experiments import metrics
from hybridlane.experiments.record import EpisodeTable

CFG = preset("paper")  # delta_1 = 2.8 m, delta_2 = 14 m; 5 m x 1.8 m bodies; lanes 3.75 m
L = CFG.road.lane_width
DT = 0.1


def table(x, y, vx=None, vy=None, ax=None, ay=None, ideal=None, lane=None):
    """A one-episode table from [steps, N] arrays (speeds default to finite differences of nothing: 0)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    zeros = np.zeros_like(x)
    steps = x.shape[0]
    vehicles = {
        "x": x, "y": y,
        "vx": zeros if vx is None else np.asarray(vx, float), "vy": zeros if vy is None else np.asarray(vy, float),
        "ax": zeros if ax is None else np.asarray(ax, float), "ay": zeros if ay is None else np.asarray(ay, float),
        "lane": (np.floor(x / L).astype(int) + 1) if lane is None else lane,
    }
    ego = {"ideal_lane": np.ones(steps) if ideal is None else np.asarray(ideal, float),
           "reward_total": np.r_[np.nan, -np.ones(steps - 1)]}
    return EpisodeTable.from_arrays(0, DT * np.arange(steps), vehicles, ego)


def closing_on_leader(steps=21):
    """Ego at 10 m/s, 45 m (bumper) behind a 5 m/s leader in lane 1; a far car in lane 2."""
    t = DT * np.arange(steps)
    y = np.column_stack((10 * t, 50 + 5 * t, 30 + 10 * t))
    x = np.column_stack((np.full(steps, 0.5 * L), np.full(steps, 0.5 * L), np.full(steps, 1.5 * L)))
    vy = np.column_stack((np.full(steps, 10.0), np.full(steps, 5.0), np.full(steps, 10.0)))
    return table(x, y, vy=vy), t


def test_inverse_ttc_with_constant_closing_speed():
    tab, t = closing_on_leader()
    time, values = metrics.inverse_ttc_series(tab, CFG)
    assert np.allclose(time, t)
    assert np.allclose(values, 5.0 / (50.0 - 5.0 * t))  # closing speed over centre gap
    assert metrics.max_inverse_ttc(tab, CFG) == pytest.approx(5.0 / 40.0)
    body = metrics.max_inverse_ttc(tab, CFG, gap="body")
    assert body == pytest.approx(5.0 / 35.0)  # over the bumper gap
    assert metrics.min_ttc(tab, CFG) == pytest.approx(35.0 / 5.0)
    assert metrics.min_gap_to_leader(tab, CFG) == pytest.approx(35.0)
    assert not metrics.collision(tab, CFG)


def test_an_opening_gap_is_no_risk():
    tab, _ = closing_on_leader()
    vy = tab.pivot("vy")
    vy[:, 0] = 2.0  # slower than the leader
    opening = table(tab.pivot("x"), tab.pivot("y"), vy=vy)
    assert metrics.max_inverse_ttc(opening, CFG) == 0.0
    assert np.isnan(metrics.min_ttc(opening, CFG))


def test_lateral_inverse_ttc_alongside():
    # A car level with the ego in lane 2; the ego drifts right at 0.5 m/s: 0.5 / 3.75.
    x = np.array([[0.5 * L, 1.5 * L]] * 3)
    y = np.zeros((3, 2))
    vx = np.array([[0.5, 0.0]] * 3)
    assert metrics.max_inverse_ttc(table(x, y, vx=vx), CFG) == pytest.approx(0.5 / 3.75)
    assert metrics.max_inverse_ttc(table(x, y, vx=-vx), CFG) == 0.0  # drifting away
    # 20 m ahead: neither alongside (>= delta_2) nor overlapping (>= delta_1)
    assert metrics.max_inverse_ttc(table(x, y + [0.0, 20.0], vx=vx), CFG) == 0.0


def test_both_conditions_take_the_larger():
    # |dx| = 2 < delta_1 and |dy| = 10 < delta_2: longitudinal 1/10, lateral 0.5/2 -> 0.25
    x = np.array([[0.0 + 3.0, 5.0]] * 2)
    y = np.array([[0.0, 10.0]] * 2)
    vx = np.array([[0.5, 0.0]] * 2)
    vy = np.array([[6.0, 5.0]] * 2)
    assert metrics.max_inverse_ttc(table(x, y, vx=vx, vy=vy), CFG) == pytest.approx(0.25)


def test_no_lateral_ratio_without_a_lateral_gap():
    # settled 10 m behind a car in the same lane, drifting 1 mm/s towards its centreline from 1e-9 m:
    # the lateral ratio would be 1e-3 / 1e-9; only the longitudinal one (closing 1 m/s over 10 m) counts
    x = np.array([[0.5 * L + 1e-9, 0.5 * L]] * 2)
    y = np.array([[0.0, 10.0]] * 2)
    vx = np.array([[-1e-3, 0.0]] * 2)
    vy = np.array([[6.0, 5.0]] * 2)
    assert metrics.max_inverse_ttc(table(x, y, vx=vx, vy=vy), CFG) == pytest.approx(0.1)


def test_comfort_over_the_applied_accelerations():
    steps = 11
    ax = np.full((steps, 1), 0.3)
    ay = np.full((steps, 1), -2.0)
    ax[0], ay[0] = 100.0, 100.0  # step 0 is the initial state: not an applied acceleration
    tab = table(np.full((steps, 1), 0.5 * L), np.zeros((steps, 1)), ax=ax, ay=ay)
    assert metrics.comfort(tab) == pytest.approx(0.09 + 4.0)
    ay[1:6] = 0.0  # half the steps without longitudinal acceleration
    tab = table(np.full((steps, 1), 0.5 * L), np.zeros((steps, 1)), ax=ax, ay=ay)
    assert metrics.comfort(tab) == pytest.approx(0.09 + 2.0)


def test_a_single_lane_change():
    steps = 41
    x0 = np.interp(np.arange(steps), [5, 36], [0.5 * L, 1.5 * L])  # centre crosses L between steps 20 and 21
    x = np.column_stack((x0,))
    y = np.column_stack((8.0 * DT * np.arange(steps),))
    vy = np.full((steps, 1), 8.0)
    tab = table(x, y, vy=vy, ideal=np.full(steps, 2.0))
    assert metrics.lane_changes(tab) == pytest.approx([2.1])
    assert metrics.time_off_ideal_lane(tab) == pytest.approx(2.0)  # steps 1..20 in lane 1, ideal lane 2
    assert metrics.mean_speed(tab) == pytest.approx(8.0)
    m = metrics.episode_metrics(tab, CFG)
    assert m["lane_changes"] == 1.0 and m["first_lane_change_time"] == pytest.approx(2.1)
    assert m["final_lane"] == 2.0 and m["collision"] == 0.0 and m["boundary_exit"] == 0.0
    assert m["return"] == pytest.approx(-(steps - 1))
    assert np.isnan(m["min_gap_to_leader"])  # never a leader
    assert set(m) == set(metrics.METRIC_NAMES)


def test_a_collision_and_a_boundary_exit():
    # The ego (10 m/s) runs into a stopped car 20 m ahead: bodies overlap once the centre gap < 5 m.
    steps = 20
    t = DT * np.arange(steps)
    y = np.column_stack((10 * t, np.full(steps, 20.0)))
    x = np.full((steps, 2), 0.5 * L)
    vy = np.column_stack((np.full(steps, 10.0), np.zeros(steps)))
    crash = table(x, y, vy=vy)
    assert metrics.collision(crash, CFG)
    assert not metrics.collision(table(x[:15], y[:15], vy=vy[:15]), CFG)  # 15 m -> 6 m centre gap: clear
    off = table(np.array([[1.875], [1.0], [0.8]]), np.zeros((3, 1)))
    assert metrics.boundary_exit(off, CFG)  # 0.8 - 0.9 < 0: the body leaves the road
    assert not metrics.boundary_exit(table(np.array([[1.875], [1.0]]), np.zeros((2, 1))), CFG)


@pytest.mark.parametrize("scenario", [1, 3])
def test_inverse_ttc_reward_term_is_minus_the_metric_series(scenario):
    """The env's inverse_ttc term (roles V1..V4) equals -(Eq. 30 series) of metrics.py (all vehicles)."""
    from hybridlane.baselines import MobilIdmController
    from hybridlane.envs.lane_change import LaneChangeEnv
    from hybridlane.experiments.record import record_episode

    cfg = preset("paper")  # one physics step per decision: one term value per step
    env = LaneChangeEnv(scenario, cfg)
    table = record_episode(env, MobilIdmController(cfg), seed=0, perturb=True)
    _, series = metrics.inverse_ttc_series(table, cfg)
    term = table.pivot("reward_inverse_ttc")[1:, 0]
    assert series[1:].max() > 0.05  # the baseline does close on someone
    np.testing.assert_allclose(-term, series[1:], atol=1e-12)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_inverse_ttc_threshold_is_a_hinge(backend):
    """With reward.inverse_ttc_threshold = h the term is -max(0, series - h): 0 below h, -(series - h) above."""
    from hybridlane.baselines import MobilIdmController
    from hybridlane.config import with_overrides
    from hybridlane.envs.lane_change import LaneChangeEnv
    from hybridlane.experiments.record import record_episode

    if backend == "numba":
        pytest.importorskip("numba")
    h = 0.05
    cfg = with_overrides(preset("paper"), [f"reward.inverse_ttc_threshold={h}"])
    table = record_episode(LaneChangeEnv(1, cfg, backend=backend), MobilIdmController(cfg), seed=0, perturb=True)
    _, series = metrics.inverse_ttc_series(table, cfg)
    term = table.pivot("reward_inverse_ttc")[1:, 0]
    assert (series[1:] > h).any() and ((series[1:] > 0) & (series[1:] < h)).any()  # both sides are tested
    np.testing.assert_allclose(-term, np.maximum(series[1:] - h, 0.0), atol=1e-12)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_inverse_ttc_margins_widen_the_terms_thresholds_only(backend):
    """With margins (m_1, m_2) the term is -(Eq. 30 series) on delta_1 + m_1 and delta_2 + m_2; R1 keeps Table 2's."""
    from hybridlane.baselines import MobilIdmController
    from hybridlane.config import with_overrides
    from hybridlane.envs.lane_change import LaneChangeEnv
    from hybridlane.experiments.record import record_episode

    if backend == "numba":
        pytest.importorskip("numba")
    m1, m2 = 0.5, 20.0
    base = preset("paper")
    cfg = with_overrides(base, [f"reward.inverse_ttc_delta_1_margin={m1}", f"reward.inverse_ttc_delta_2_margin={m2}"])
    wide = with_overrides(base, [f"reward.delta_1={base.reward.delta_1 + m1}", f"reward.delta_2={base.reward.delta_2 + m2}"])
    table = record_episode(LaneChangeEnv(1, cfg, backend=backend), MobilIdmController(cfg), seed=0, perturb=True)
    plain = record_episode(LaneChangeEnv(1, base, backend=backend), MobilIdmController(base), seed=0, perturb=True)
    _, narrow = metrics.inverse_ttc_series(table, base)
    _, widened = metrics.inverse_ttc_series(table, wide)
    term = table.pivot("reward_inverse_ttc")[1:, 0]
    assert (widened[1:] > narrow[1:] + 1e-6).any()  # the margins do count closing that Table 2's deltas do not
    np.testing.assert_allclose(-term, widened[1:], atol=1e-12)
    np.testing.assert_array_equal(table.pivot("reward_safety_vehicles"), plain.pivot("reward_safety_vehicles"))
