"""Termination: collision, boundary exit, end of section and the time limit, each with the right flag."""

import numpy as np

from hybridlane.envs import LaneChangeEnv

from conftest import place

KEEP = (1, np.zeros(2))


def test_collision_terminates(paper_env):
    env = paper_env(1)
    place(env, y=[0.0, 5.3, -30.0], vy=[10.0, 5.0, 5.0])  # V1 5.3 m ahead (bodies 5 m long), closing at 5 m/s
    _, _, term, trunc, info = env.step(KEEP)
    assert info["collision"] and term and not trunc


def test_no_collision_side_by_side():
    env = LaneChangeEnv(scenario=1, preset="paper")
    env.reset(seed=0)  # V2 level with the ego in the other lane: bodies do not overlap
    _, _, term, _, info = env.step(KEEP)
    assert not info["collision"] and not term


def test_lateral_overlap_is_a_collision(paper_env):
    env = paper_env(1)
    # ego drifting right into V2 alongside: |dx| < width 1.8 m with |dy| < length 5 m
    place(env, x=[3.9, 1.875, 5.625], vx=[1.0, 0, 0])
    _, _, term, _, info = env.step((2, np.array([0.3, 0.0])))
    assert info["collision"] and term


def test_boundary_exit_terminates(paper_env):
    env = paper_env(1)
    place(env, x=[0.92, 1.875 + 100, 5.625], vx=[-1.0, 0, 0])  # body edge at 0.02 m, moving left
    _, _, term, trunc, info = env.step((0, np.array([-0.3, 0.0])))
    assert info["boundary_exit"] and term and not trunc


def test_end_of_section_terminated_in_paper_truncated_in_default(paper_env):
    env = paper_env(1)
    place(env, y=[0.0, 499.8, -30.0])
    _, _, term, trunc, info = env.step(KEEP)
    assert info["end_of_section"] and term and not trunc

    env = LaneChangeEnv(scenario=1, preset="default")
    env.reset(seed=0)
    place(env, y=[0.0, 499.0, -30.0])
    _, _, term, trunc, info = env.step(KEEP)
    assert info["end_of_section"] and not term and trunc


def test_time_limit_truncates():
    env = LaneChangeEnv(scenario=1, config={"episode": {"max_time": 1.0}}, preset="paper")
    env.reset(seed=0)
    flags = [env.step(KEEP)[2:4] for _ in range(10)]
    assert flags[-1] == (False, True) and all(f == (False, False) for f in flags[:-1])


def test_terminal_penalty_only_on_failure():
    env = LaneChangeEnv(scenario=1, preset="default")
    env.reset(seed=0)
    place(env, x=[0.95, 1.875, 5.625], y=[0.0, 200.0, -30.0], vx=[-1.0, 0, 0])
    _, reward, term, _, info = env.step((0, np.array([-0.3, 0.0])))
    assert term and info["boundary_exit"] and info["terminal_penalty"] == -1000.0
    assert info["reward_total"] == reward
    env.reset(seed=0)
    _, _, _, _, info = env.step(KEEP)
    assert info["terminal_penalty"] == 0.0


def test_ended_decision_step_stops_early():
    env = LaneChangeEnv(scenario=1, preset="default")  # 5 physics steps per decision
    env.reset(seed=0)
    place(env, y=[0.0, 5.3, -30.0], vy=[10.0, 5.0, 5.0])  # collides within the first physics step
    _, _, term, _, info = env.step(KEEP)
    assert term and info["vehicles"]["t"].shape == (1,)


def _brake_until_v2_leads(tie):
    """Scenario 1: the ego brakes in lane 1 until V2 (lane 2, level at t = 0) is well ahead."""
    env = LaneChangeEnv(scenario=1, config={"reward": {"ideal_lane_tie": tie}}, preset="paper")
    _, info = env.reset(seed=0)
    ideal = [info["ideal_lane"]]
    for _ in range(40):  # 4 s at -3 m/s^2 (the ego stops after ~1.7 s), keeping lane
        _, _, _, _, info = env.step((1, np.array([0.0, -3.0])))
        ideal.append(info["ideal_lane"])
    assert info["neighbours"]["V3"] == 2  # V2 now leads lane 2, at V1's speed: a tie in Eq. 7
    return ideal


def test_braking_makes_lane_1_ideal_under_eq_7_but_not_with_the_previous_tie_rule():
    assert _brake_until_v2_leads("current")[0] == 2 and _brake_until_v2_leads("current")[-1] == 1
    assert set(_brake_until_v2_leads("previous")) == {2}
