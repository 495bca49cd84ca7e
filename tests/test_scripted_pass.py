"""The scripted patient pass (baselines/scripted_pass.py): its control laws against hand-computed
commands, and its episodes against the criteria and MOBIL+IDM."""

from __future__ import annotations

import numpy as np
import pytest

from hybridlane.baselines import MobilIdmController, ScriptedPassController
from hybridlane.config import preset, with_overrides
from hybridlane.experiments import UsageError, metrics
from hybridlane.experiments.criteria import episode_checks
from hybridlane.experiments.evaluate import episode_seeds, make_controller, reference_config
from hybridlane.experiments.record import record_batch
from hybridlane.sim.actions import CHANGE_RIGHT, KEEP_LANE

LANE_1, LANE_2 = 1.875, 5.625  # m, the lane centres at the default lane width 3.75 m


def vehicles(x, y, vy, lanes, vx=None, ay=None):
    """One environment's state: ego, V1 (lane 1), V2 (lane 2), V3 (lane 1), V4 (lane 2), as Table 3 orders them."""
    n = len(x)
    return {"t": np.zeros(1), "x": np.array([x], float), "y": np.array([y], float),
            "vx": np.zeros((1, n)) if vx is None else np.array([vx], float), "vy": np.array([vy], float),
            "ay": np.zeros((1, n)) if ay is None else np.array([ay], float), "lane": np.array([lanes], np.int64)}


@pytest.fixture
def cfg():
    return reference_config(preset("default"))


def no_jerk_limit(cfg):
    return with_overrides(cfg, ["scripted_pass.jerk=1e6"])


def test_follows_lane_2s_leader_towards_the_time_gap_tau(cfg):
    """Past V2 and in lane 2: v_ref = v_L + follow_gain (dy_L - d_s - tau v_L), a_y = speed_gain (v_ref - v)
    within follow_acceleration; on lane 2's centre the lateral command is 0 and k keeps the lane."""
    cfg = no_jerk_limit(cfg)
    p, rc = cfg.scripted_pass, cfg.reward
    ctrl = ScriptedPassController(cfg)
    state = vehicles(x=[LANE_2, LANE_1, LANE_2, LANE_1, LANE_2], y=[100, 150, 70, 160, 130],
                     vy=[6.5, 5, 5, 6, 6], lanes=[2, 1, 2, 1, 2])
    k, a = ctrl.act_batch(None, state)
    v_ref = 6 + p.follow_gain * (30 - rc.standstill_distance - rc.tau * 6)
    assert a[0, 1] == pytest.approx(np.clip(p.speed_gain * (v_ref - 6.5), -p.follow_acceleration, p.follow_acceleration))
    assert a[0, 0] == 0.0 and k[0] == KEEP_LANE
    # at the time gap tau (centre to centre, Eq. 15-16) and the leader's speed, nothing to do
    at_rest = vehicles(x=[LANE_2, LANE_1, LANE_2, LANE_1, LANE_2], y=[100, 150, 70, 160, 100 + rc.standstill_distance + rc.tau * 6],
                       vy=[6, 5, 5, 6, 6], lanes=[2, 1, 2, 1, 2])
    assert ctrl.act_batch(None, at_rest)[1][0, 1] == pytest.approx(0.0, abs=1e-12)


def test_closes_a_long_gap_up_to_follow_speed_max(cfg):
    """Far behind lane 2's leader the speed target is capped at scripted_pass.follow_speed_max (scenario 4's
    leaders drive near the free-flow speed), while passing V2 and without a leader at road.free_flow_speed."""
    cfg = with_overrides(no_jerk_limit(cfg), ["scripted_pass.follow_speed_max=19", "scripted_pass.speed_gain=1",
                                              "scripted_pass.follow_acceleration=3", "scripted_pass.pass_acceleration=3"])
    v = cfg.road.free_flow_speed + 2.0  # 17 m/s
    far = vehicles(x=[LANE_2, LANE_1, LANE_2, LANE_1, LANE_2], y=[100, 150, 70, 300, 300], vy=[v, 5, 5, 12, 12],
                   lanes=[2, 1, 2, 1, 2])
    # v_ref = 12 + g (200 - 10 - 24) > 19: capped there, a = 1 x (19 - 17)
    assert 12 + cfg.scripted_pass.follow_gain * (200 - 10 - 24) > 19
    assert ScriptedPassController(cfg).act_batch(None, far)[1][0, 1] == pytest.approx(19 - v)
    no_leader = vehicles(x=[LANE_2, LANE_1, LANE_2, LANE_1, LANE_2], y=[100, 150, 70, 160, 30], vy=[v, 5, 5, 6, 6],
                         lanes=[2, 1, 2, 1, 2])
    assert ScriptedPassController(cfg).act_batch(None, no_leader)[1][0, 1] == pytest.approx(-2.0)  # to free flow


def test_feeds_an_accelerating_leaders_acceleration_forward(cfg):
    """scripted_pass.follow_feedforward f: behind a leader accelerating at a_L, v_ref loses f tau a_L (the gap
    tau v_L grows by tau a_L per second) and the command gains f a_L beyond follow_acceleration; V2's and
    lane 1's accelerations do not count, and at f = 0 (the default) nor does the leader's."""
    cfg = no_jerk_limit(cfg)
    p, rc = cfg.scripted_pass, cfg.reward
    assert p.follow_feedforward == 0.0
    state = dict(x=[LANE_2, LANE_1, LANE_2, LANE_1, LANE_2], y=[100, 150, 70, 160, 130], vy=[5, 5, 5, 6, 6],
                 lanes=[2, 1, 2, 1, 2])
    plain = ScriptedPassController(cfg).act_batch(None, vehicles(**state))[1]
    assert np.array_equal(ScriptedPassController(cfg).act_batch(None, vehicles(**state, ay=[0, 0.4, -0.3, 0.2, 0.8]))[1], plain)
    for f in (0.5, 1.0):
        fed = with_overrides(cfg, [f"scripted_pass.follow_feedforward={f}"])
        a = ScriptedPassController(fed).act_batch(None, vehicles(**state, ay=[0, 0.4, -0.3, 0.2, 0.8]))[1]
        v_ref = 6 - rc.tau * f * 0.8 + p.follow_gain * (30 - rc.standstill_distance - rc.tau * 6)
        feedback = np.clip(p.speed_gain * (v_ref - 5), -p.follow_acceleration, p.follow_acceleration)
        assert a[0, 1] == pytest.approx(feedback + f * 0.8)
        assert a[0, 1] > p.follow_acceleration  # the feed-forward goes beyond the feedback's bound
        # before the pass is done there is nothing to follow yet
        before = ScriptedPassController(fed).act_batch(None, vehicles(
            x=[LANE_1, LANE_1, LANE_2, LANE_1, LANE_2], y=[0, 50, 0, 70, 70], vy=[5, 5, 5, 6, 6], lanes=[1, 1, 2, 1, 2],
            ay=[0, 0, 0, 0, 0.8]))[1]
        assert np.array_equal(before, ScriptedPassController(cfg).act_batch(None, vehicles(
            x=[LANE_1, LANE_1, LANE_2, LANE_1, LANE_2], y=[0, 50, 0, 70, 70], vy=[5, 5, 5, 6, 6], lanes=[1, 1, 2, 1, 2]))[1])


def test_passes_v2_creeping_towards_lane_2_with_the_command_rate_limited(cfg):
    """Level with V2 at the start: the target is v_V2 + pass_speed_margin, the first command is limited to
    jerk x dt; the lateral command tracks the creep creep_gain (|dx_V2| - w) at lateral_speed_gain,
    within lateral_acceleration, and k = 2 for a rightward a_x."""
    p, dyn = cfg.scripted_pass, cfg.dynamics
    ctrl = ScriptedPassController(cfg)
    state = vehicles(x=[LANE_1, LANE_1, LANE_2, LANE_1, LANE_2], y=[0, 50, 0, 70, 70], vy=[5, 5, 5, 6, 6],
                     lanes=[1, 1, 2, 1, 2])
    k, a = ctrl.act_batch(None, state)
    assert p.speed_gain * p.pass_speed_margin > p.jerk * dyn.dt  # so the rate limit binds
    assert a[0, 1] == pytest.approx(p.jerk * dyn.dt)
    creep = p.creep_gain * (LANE_2 - LANE_1 - cfg.reward.delta_1)
    assert a[0, 0] == pytest.approx(min(p.lateral_speed_gain * creep, p.lateral_acceleration))
    assert k[0] == CHANGE_RIGHT
    # the next command may rise by jerk x dt again
    assert ctrl.act_batch(None, state)[1][0, 1] == pytest.approx(min(2 * p.jerk * dyn.dt, p.pass_acceleration))


def test_closing_on_lane_1s_leader_is_capped_while_within_delta_1(cfg):
    """Near lane 1's centre, v_ref <= v_V1 + origin_gain (dy_V1 - d_s): with V1 15 m ahead the cap binds."""
    cfg = no_jerk_limit(cfg)
    p, rc = cfg.scripted_pass, cfg.reward
    state = vehicles(x=[LANE_1, LANE_1, LANE_2, LANE_1, LANE_2], y=[0, 15, -3, 70, 70], vy=[5, 5, 5, 6, 6],
                     lanes=[1, 1, 2, 1, 2])
    cap = 5 + p.origin_gain * (15 - rc.standstill_distance)
    assert cap < 5 + p.pass_speed_margin
    a = ScriptedPassController(cfg).act_batch(None, state)[1]
    assert a[0, 1] == pytest.approx(np.clip(p.speed_gain * (cap - 5), -p.pass_acceleration, p.pass_acceleration))


def test_the_move_to_lane_2_brakes_onto_its_centre(cfg):
    """move_distance ahead of V2 the move starts: v_x,ref = min(lateral_speed, sqrt(2 share a_lat e),
    lateral_position_gain e) for the distance e to lane 2's centre."""
    p = cfg.scripted_pass
    for e, vx in ((2.5, 0.2), (0.3, 0.35), (0.05, 0.0)):
        state = vehicles(x=[LANE_2 - e, LANE_1, LANE_2, LANE_1, LANE_2], y=[100, 200, 100 - p.move_distance - 1, 300, 300],
                         vy=[6, 5, 5, 6, 6], lanes=[1 if e > 1.875 else 2, 1, 2, 1, 2], vx=[vx, 0, 0, 0, 0])
        a = ScriptedPassController(cfg).act_batch(None, state)[1]
        ref = min(p.lateral_speed, np.sqrt(2 * p.lateral_braking_share * p.lateral_acceleration * e),
                  p.lateral_position_gain * e)
        assert a[0, 0] == pytest.approx(np.clip(p.lateral_speed_gain * (ref - vx), -p.lateral_acceleration,
                                                p.lateral_acceleration))


def test_act_is_the_one_environment_case_of_act_batch(cfg):
    state = vehicles(x=[LANE_1, LANE_1, LANE_2, LANE_1, LANE_2], y=[0, 50, -1, 70, 70], vy=[5.2, 5, 5, 6, 6],
                     lanes=[1, 1, 2, 1, 2])
    k, a = ScriptedPassController(cfg).act_batch(None, state)
    kk, aa = ScriptedPassController(cfg).act(np.zeros(24), {"vehicles": state})
    assert kk == k[0] and np.array_equal(aa, a[0])


@pytest.mark.parametrize("decision_steps", [1, 5])
def test_it_passes_v2_without_lingering_and_below_mobil_idm(cfg, decision_steps):
    """Scenario 2, the unperturbed start and 20 perturbed ones (not the evaluation's seeds), acting every
    physics step (as evaluated) or held for the 0.5 s decision (as a demonstrator): criteria 1-4 in every
    episode, and mean C and mean max inverse TTC below MOBIL+IDM's on the same starts."""
    seeds = episode_seeds(3000, 20)
    perturb = [False] + [True] * 20
    own = with_overrides(cfg, [f"dynamics.decision_steps={decision_steps}"])
    ctrl = ScriptedPassController(own)
    ctrl.decision_steps = decision_steps
    tables = record_batch(own, 2, ctrl, seeds, perturb)
    every_step = with_overrides(cfg, ["dynamics.decision_steps=1"])  # MOBIL+IDM as the evaluation runs it
    base = record_batch(every_step, 2, MobilIdmController(every_step), seeds, perturb)
    for table in tables:
        checks = episode_checks(table, 2, own)
        assert checks["safe"] and checks["lanes"] and checks["no_lingering"] and checks["v2"]
        assert checks["v2_relation"] == "ahead"
    for measure in (metrics.comfort, lambda tb: metrics.max_inverse_ttc(tb, own)):
        assert np.mean([measure(tb) for tb in tables[1:]]) < np.mean([measure(tb) for tb in base[1:]])


def test_make_controller_names_it_for_the_one_change_scenarios(cfg):
    assert isinstance(make_controller("scripted-pass", 2, cfg), ScriptedPassController)
    with pytest.raises(UsageError, match="scenarios 1, 2, 4, not 3"):
        make_controller("scripted-pass", 3, cfg)
