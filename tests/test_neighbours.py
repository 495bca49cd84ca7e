import numpy as np
import pytest

from hybridlane.sim.neighbours import MISSING, find_neighbours, ideal_lane, lane_centre
from hybridlane.sim.observation import OBSERVATION_NAMES

from conftest import place


def roles_of(y, lanes):
    roles, found = find_neighbours(np.array([y], float), np.array([lanes]))
    return roles[0].tolist(), found[0].tolist()


def test_roles_leader_follower_each_lane():
    # ego lane 1 at 0; vehicles: lane 1 at 50 and -20, lane 2 at 30 and -5, lane 1 at 80
    roles, found = roles_of([0, 50, -20, 30, -5, 80], [1, 1, 1, 2, 2, 1])
    assert roles == [1, 2, 3, 4]  # nearest leader (50 beats 80), follower, adjacent leader, follower
    assert all(found)


def test_level_vehicle_is_a_follower_and_missing_roles():
    roles, found = roles_of([0, 50, 0], [1, 1, 2])  # scenario 1 at t = 0
    assert roles == [1, MISSING, MISSING, 2]
    assert found == [True, False, False, True]


def test_ideal_lane_eq_7():
    vy = np.array([[5.0, 5.0, 6.0]])
    roles = np.array([[1, MISSING, 2, MISSING]])
    found = roles != MISSING
    assert ideal_lane(np.array([1]), roles, found, vy, 15.0)[0] == 2  # V3 faster
    vy_equal = np.array([[5.0, 5.0, 5.0]])
    assert ideal_lane(np.array([1]), roles, found, vy_equal, 15.0)[0] == 1  # not strictly faster
    # missing adjacent leader counts as v_f = 15 > 5
    roles_missing = np.array([[1, MISSING, MISSING, 2]])
    assert ideal_lane(np.array([1]), roles_missing, roles_missing != MISSING, vy, 15.0)[0] == 2
    # missing current leader counts as v_f: the adjacent one at 6 is not faster
    roles_free = np.array([[MISSING, MISSING, 2, MISSING]])
    assert ideal_lane(np.array([2]), roles_free, roles_free != MISSING, vy, 15.0)[0] == 2


def test_ideal_lane_tie_keeps_the_previous_ideal_lane_when_asked():
    vy_equal = np.array([[5.0, 5.0, 5.0], [5.0, 5.0, 5.0], [5.0, 5.0, 6.0]])
    roles = np.array([[1, MISSING, 2, MISSING]] * 3)
    found = roles != MISSING
    ego_lane, previous = np.array([1, 2, 1]), np.array([2, 1, 1])
    # rows 0-1: tie, so the previous ideal lane (not the current lane, as Eq. 7 alone gives); row 2: V3 faster wins
    assert ideal_lane(ego_lane, roles, found, vy_equal, 15.0, previous).tolist() == [2, 1, 2]
    assert ideal_lane(ego_lane, roles, found, vy_equal, 15.0).tolist() == [1, 2, 2]


def test_lane_centre_eq_8():
    assert lane_centre(np.array([1, 2]), 3.75) == pytest.approx([1.875, 5.625])


def test_roles_and_ideal_lane_as_the_ego_crosses_the_line(paper_env):
    env = paper_env(1)
    # ego 10 m ahead of V2, left of the lane line (3.75 m), moving right at 0.5 m/s
    place(env, x=[3.68, 1.875, 5.625], y=[10.0, 50.0, 0.0], vx=[0.5, 0, 0], vy=[5.0, 5.0, 5.0])
    obs, _, _, _, info = env.step((2, np.array([0.01, 0.0])))  # centre at ~3.73: still lane 1
    assert info["vehicles"]["lane"][-1, 0] == 1
    assert info["neighbours"] == {"V1": 1, "V2": MISSING, "V3": MISSING, "V4": 2}
    assert info["ideal_lane"] == 2
    names = list(OBSERVATION_NAMES)
    assert obs[names.index("dn_0")] == -1.0
    obs, _, _, _, info = env.step((2, np.array([0.01, 0.0])))  # centre at ~3.78: lane 2
    assert info["vehicles"]["lane"][-1, 0] == 2
    # now in lane 2: no leader, V2 (vehicle 2) follows; V1 (vehicle 1) leads the adjacent lane
    assert info["neighbours"] == {"V1": MISSING, "V2": 2, "V3": 1, "V4": MISSING}
    assert info["ideal_lane"] == 2  # own lane free (v_f) vs adjacent leader at 5 m/s
    assert obs[names.index("dn_0")] == 0.0
    assert obs[names.index("V3.dn")] == 1.0  # lane 2 minus lane 1
    assert obs[names.index("V2.dy")] == pytest.approx(10.0, abs=1e-4)  # both at 5 m/s: the gap holds


def test_roles_before_the_line(paper_env):
    env = paper_env(1)
    place(env, x=[3.5, 1.875, 5.625], y=[10.0, 50.0, 0.0], vy=[5.0, 5.0, 5.0])
    obs, _, _, _, info = env.step((1, np.zeros(2)))
    assert info["neighbours"] == {"V1": 1, "V2": MISSING, "V3": MISSING, "V4": 2}
    assert info["ideal_lane"] == 2
    names = list(OBSERVATION_NAMES)
    assert obs[names.index("dn_0")] == -1.0
    assert obs[names.index("dp_c")] == pytest.approx(5.625 - 3.5, abs=1e-5)
