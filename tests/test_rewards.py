"""Each reward term against hand-computed values of the paper's equations (Eq. 11-19, Table 2)."""

import math

import numpy as np
import pytest

from hybridlane.config import Config, with_overrides
from hybridlane.sim import rewards

CFG = Config()  # delta = (2.8, 14, 1.5), tau 2, d_s 10, R^b -20, v_f 15, L 3.75


def block_of(*pairs):
    """One env, the four roles; (dx, dy) per role, the other features zero."""
    b = np.zeros((1, 4, 5))
    for i, (dx, dy) in enumerate(pairs):
        b[0, i, 0], b[0, i, 1] = dx, dy
    return b


def r1(pairs, found=(True, True, True, True)):
    return rewards.safety_vehicles(block_of(*pairs), np.array([found]), CFG)[0]


def test_r1_inside_both_thresholds():
    # log2(7 / 14) + log2(1.4 / 2.8) = -1 - 1
    far = (3.75, 100.0)
    assert r1([(1.4, -7.0), far, far, far]) == pytest.approx(-2.0)


def test_r1_uses_magnitudes_and_sums_roles():
    far = (3.75, 100.0)
    expected = 2 * (math.log2(3.5 / 14) + math.log2(0.7 / 2.8))
    assert r1([(-0.7, 3.5), (0.7, -3.5), far, far]) == pytest.approx(expected)


def test_r1_exactly_at_thresholds_is_zero():
    assert r1([(2.8, 1.0), (1.0, 14.0), (2.8, 14.0), (0.0, -14.0)]) == 0.0


def test_r1_needs_both_axes_close():
    # laterally alongside (dy = 0) but one lane away: no risk (scenario 1 at t = 0)
    assert r1([(3.75, 0.0), (0.5, 20.0), (3.75, 50.0), (3.75, -50.0)]) == 0.0


def test_r1_zero_distance_is_bounded_by_rb():
    far = (3.75, 100.0)
    assert r1([(0.0, 0.0), far, far, far]) == pytest.approx(2 * CFG.reward.bound)
    assert r1([(1.4, 0.0), far, far, far]) == pytest.approx(CFG.reward.bound - 1.0)


def test_r1_missing_neighbour_counts_nothing():
    far = (3.75, 100.0)
    assert r1([(0.0, 1.0), far, far, far], found=(False, True, True, True)) == 0.0


@pytest.mark.parametrize(
    "x0, expected",
    [
        (1.875, 0.0),
        (1.5, 0.0),  # exactly delta_3 from the upper edge
        (0.75, -1.0),  # log2(0.75 / 1.5)
        (7.5 - 0.375, -2.0),  # lower edge: log2(0.375 / 1.5)
        (6.0, 0.0),
        (0.0, -20.0),  # zero distance: R^b, not -inf
    ],
)
def test_r2_boundary(x0, expected):
    assert rewards.safety_boundary(np.array([x0]), CFG)[0] == pytest.approx(expected)


@pytest.mark.parametrize(
    "gap, has_leader, v0, expected",
    [
        (100.0, False, 5.0, -20.0),  # no leader: v* = v_f = 15, -(10)^2 bounded by R^b
        (100.0, False, 12.0, -9.0),
        (100.0, False, 15.0, 0.0),
        (30.0, True, 8.0, -4.0),  # v* = (30 - 10) / 2 = 10
        (40.0, True, 14.0, -1.0),  # exactly d = tau v_f + d_s = 40: v* = v_f
        (39.0, True, 14.0, -(14.5 - 14.0) ** 2),
        (5.0, True, 3.0, -9.0),  # v* = max(0, (5 - 10) / 2) = 0
        (50.0, True, 15.0, 0.0),  # leader beyond d: free flow
    ],
)
def test_r3_car_following(gap, has_leader, v0, expected):
    got = rewards.car_following(np.array([gap]), np.array([has_leader]), np.array([v0]), CFG)[0]
    assert got == pytest.approx(expected)


def test_r3_floor_scale_lowers_only_r3s_floor():
    """reward.car_following_bound_scale = 2: R3's floor is 2 R^b = -40, so a speed error of 6 m/s costs 36
    where Eq. 14 stops at 20; R1 and R2 keep R^b's floor (2^R^b)."""
    deep = with_overrides(CFG, ["reward.car_following_bound_scale=2"])
    gap, leader = np.array([100.0, 100.0, 50.0]), np.array([False, False, True])
    v0 = np.array([9.0, 5.0, 10.0])  # errors 6, 10 and 5 (v* = v_f = 15 beyond the headway)
    assert rewards.car_following(gap, leader, v0, CFG) == pytest.approx([-20.0, -20.0, -20.0])
    assert rewards.car_following(gap, leader, v0, deep) == pytest.approx([-36.0, -40.0, -25.0])
    edges = np.array([0.5, 3.0])
    assert rewards.safety_boundary(edges, deep) == pytest.approx(rewards.safety_boundary(edges, CFG))


def test_desired_speed_eq_16_17():
    gaps = np.array([0.0, 10.0, 20.0, 39.99, 40.0, 80.0])
    v = rewards.desired_speed(gaps, np.ones(6, bool), CFG)
    assert v == pytest.approx([0.0, 0.0, 5.0, 14.995, 15.0, 15.0])


def test_r4_cap():
    """reward.lane_keeping_cap = 1 m: -min(offset^2, 1); within 1 m of the centre as Eq. 17."""
    capped = with_overrides(CFG, ["reward.lane_keeping_cap=1"])
    x0, centre = np.array([2.875, 1.875, 1.875, 2.375]), np.array([1.875, 1.875, 5.625, 1.875])
    assert rewards.lane_keeping(x0, centre, capped) == pytest.approx([-1.0, 0.0, -1.0, -0.25])
    assert rewards.lane_keeping(x0, centre, CFG) == pytest.approx([-1.0, 0.0, -(3.75**2), -0.25])


def test_r4_linear_near_the_centre():
    """reward.lane_keeping_linear = 0.5 m: -(|o|^2 + 2 * 0.5 |o|); the cap of 1 m applies to the sum (1 + 1 = 2)."""
    linear = with_overrides(CFG, ["reward.lane_keeping_linear=0.5"])
    x0, centre = np.array([2.875, 1.875, 1.775, 2.375, 1.875]), np.array([1.875, 1.875, 1.875, 1.875, 5.625])
    # offsets 1, 0, -0.1, 0.5, -3.75 m
    assert rewards.lane_keeping(x0, centre, linear) == pytest.approx(
        [-2.0, 0.0, -(0.01 + 0.1), -(0.25 + 0.5), -(3.75**2 + 3.75)])
    both = with_overrides(CFG, ["reward.lane_keeping_linear=0.5", "reward.lane_keeping_cap=1"])
    assert rewards.lane_keeping(x0, centre, both) == pytest.approx([-2.0, 0.0, -0.11, -0.75, -2.0])
    # the pull near the centre: Eq. 17's slope at 0.1 m is 0.2, this one's 1.2
    near = rewards.lane_keeping(np.array([1.975, 1.985]), np.array([1.875, 1.875]), linear)
    assert (near[0] - near[1]) / 0.01 == pytest.approx(1.21, abs=0.01)


def test_r4_lane_keeping():
    got = rewards.lane_keeping(np.array([2.875, 1.875, 1.875]), np.array([1.875, 1.875, 5.625]))
    assert got == pytest.approx([-1.0, 0.0, -(3.75**2)])


@pytest.mark.parametrize(
    "vx, lane, ideal, expected",
    [
        (0.2, 1, 2, 20.0),  # towards the ideal lane: +|R^b| (the text's sign, DECISIONS.md)
        (-0.2, 1, 2, -20.0),  # away from it
        (-0.5, 2, 1, 20.0),
        (0.5, 2, 1, -20.0),
        (0.3, 2, 2, 0.0),  # in the ideal lane
        (0.0, 1, 2, 0.0),  # no lateral speed
    ],
)
def test_r5_sign_form(vx, lane, ideal, expected):
    got = rewards.lane_changing(np.array([vx]), np.array([lane]), np.array([ideal]), CFG)[0]
    assert got == pytest.approx(expected)


def test_r5_speed_form_is_proportional():
    cfg = with_overrides(CFG, ["reward.lane_changing_form=speed"])
    got = rewards.lane_changing(np.array([0.5, -0.25, 1.0, 0.4]), np.array([1, 1, 1, 2]), np.array([2, 2, 2, 2]), cfg)
    assert got == pytest.approx([10.0, -5.0, 20.0, 0.0])


def test_weights_of_eq_19():
    assert rewards.weight_vector(CFG) == pytest.approx([20, 20, 0.5, 3, 1, 0, 0, 0, 0])  # comfort, efficiency, inverse TTC, time gap: ours, off


def test_comfort_term_is_minus_the_squared_acceleration():
    assert rewards.comfort(np.array([0.3, 0.0]), np.array([-2.0, 0.0])) == pytest.approx([-4.09, 0.0])


def test_efficiency_term_is_the_fraction_of_free_flow_speed():
    # v_f = 15 m/s: 5 m/s -> 1/3, at v_f -> 1, capped above v_f, standstill -> 0
    assert rewards.efficiency(np.array([5.0, 15.0, 17.0, 0.0]), CFG) == pytest.approx([1 / 3, 1.0, 1.0, 0.0])


def test_inverse_ttc_term_is_the_worst_closing_rate_over_the_roles():
    # block rows (dx, dy, dvx, dvy, dn) = ego minus neighbour, for V1..V4
    block = np.zeros((1, 4, 5))
    block[0, 0, :4] = [0.0, -20.0, 0.0, 6.0]  # V1 20 m ahead, ego 6 m/s faster: 0.3 1/s
    block[0, 1, :4] = [0.0, 10.0, 0.0, 1.0]  # V2 10 m behind, ego faster: opening, 0
    block[0, 2, :4] = [-2.0, -5.0, 0.8, 0.0]  # V3 alongside, 2 m to the right, ego moving towards it: 0.4 1/s
    block[0, 3, :4] = [0.0, 30.0, 0.0, -9.0]  # V4 30 m behind closing at 9 m/s, but not found
    found = np.array([[True, True, True, False]])
    assert rewards.inverse_ttc(block, found, CFG) == pytest.approx([-0.4])
    block[0, 2, 0] = -3.0  # beyond delta_1 = 2.8 m laterally: V3 only counts laterally, 0.8 / 3
    assert rewards.inverse_ttc(block, found, CFG) == pytest.approx([-0.3])
    block[0, 0, 1] = -0.01  # a closing leader 1 cm ahead: 600 1/s, bounded by 1 / dt
    assert rewards.inverse_ttc(block, found, CFG) == pytest.approx([-1.0 / CFG.dynamics.dt])


def test_time_gap_term_is_the_hinge_on_the_relative_time_gap_error():
    # tau 2 s, d_s 10 m, tolerance 25%, cap 1: T = (gap - 10) / v_y0
    gap = np.array([30.0, 36.0, 40.0, 25.0, 70.0, 200.0, 5.0, 40.0, 40.0])
    v = np.array([10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 0.0, 10.0])
    leader = np.array([True] * 8 + [False])
    got = rewards.time_gap(gap, leader, v, CFG)
    # T = 2 s: on tau; 2.6 s: 30% off, 0.05 beyond the band; 3 s: 0.25; 1.5 s: on the band's edge;
    # 6 s: 200% off, capped at 1; 19 s: capped; 5 m, inside d_s: T < 0, capped; stopped: capped;
    # no leader in the ideal lane: 0
    assert got == pytest.approx([0.0, -0.05, -0.25, 0.0, -1.0, -1.0, -1.0, -1.0, 0.0])


def test_time_gap_term_follows_its_tolerance_and_cap():
    cfg = with_overrides(CFG, ["reward.time_gap_tolerance=0", "reward.time_gap_cap=0.5"])
    got = rewards.time_gap(np.array([30.0, 34.0, 70.0]), np.array([True] * 3), np.array([10.0, 10.0, 10.0]), cfg)
    assert got == pytest.approx([0.0, -0.2, -0.5])  # T 2.4 s is 20% off tau; 6 s, capped at 0.5


def test_time_left_is_the_first_vehicles_arrival_at_constant_speed():
    """reward.time_gap_window's estimate of the episode's end: the least (L - y) / v_y over the vehicles that
    move forward; a stopped or reversing vehicle never arrives, and with none moving the end is never."""
    y = np.array([[0.0, 400.0, 100.0], [490.0, 10.0, 200.0]])  # [N = 2, E = 3], L = 500 m
    vy = np.array([[10.0, 0.0, -1.0], [5.0, 20.0, 0.0]])
    got = rewards.time_left_rows(y, vy, 500.0)
    assert got[:2] == pytest.approx([10.0 / 5.0, 490.0 / 20.0])  # 2 s (not 50 s); the stopped one ignored
    assert got[2] == np.inf
