import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import hybridlane
from hybridlane.envs import LaneChangeEnv
from hybridlane.sim.observation import OBSERVATION_NAMES, extra_bounds, extra_names, observation_names
from hybridlane.sim.rewards import TERM_NAMES, weight_vector

from conftest import place


@pytest.mark.parametrize("scenario", [1, 2, 3, 4])
def test_check_env_passes_with_only_the_unit_warning(scenario):
    env = gym.make(hybridlane.ENV_ID, scenario=scenario, render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    messages = [str(w.message) for w in caught]
    # the one warning we keep: the action Box is in physical units (m/s^2), not [-1, 1]
    assert all("symmetric and normalized" in m for m in messages), messages


def test_spaces():
    env = LaneChangeEnv(scenario=1)
    assert env.observation_space.shape == (24,) and len(OBSERVATION_NAMES) == 24
    k_space, a_space = env.action_space.spaces
    assert k_space.n == 3
    assert a_space.low == pytest.approx([-0.3, -3.0]) and a_space.high == pytest.approx([0.3, 3.0])


def test_initial_observation_scenario_1():
    env = LaneChangeEnv(scenario=1, preset="paper")
    obs, info = env.reset(seed=0)
    named = dict(zip(OBSERVATION_NAMES, obs.tolist()))
    assert named["V1.dy"] == -50.0 and named["V1.dx"] == 0.0  # V1 50 m ahead in the same lane
    assert named["V4.dy"] == 0.0 and named["V4.dx"] == -3.75 and named["V4.dn"] == -1.0  # V2 alongside
    assert named["V2.dy"] == 200.0 and named["V3.dy"] == -200.0  # sentinels at observation.missing_gap
    assert named["V3.dvy"] == 0.0 and named["V3.dn"] == -1.0
    assert [named[k] for k in ("dp_r", "dp_l", "dp_c", "dn_0")] == [1.875, 5.625, 3.75, -1.0]
    assert info["ideal_lane"] == 2


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action_raises_naming_the_value(bad):
    env = LaneChangeEnv(scenario=1)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=str(bad).replace("inf", "inf")):
        env.step((1, np.array([0.0, bad])))


def test_bad_k_raises():
    env = LaneChangeEnv(scenario=1)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="k must be 0, 1 or 2, got 3"):
        env.step((3, np.zeros(2)))


@pytest.mark.parametrize(
    "k, params, applied, projected",
    [
        (0, [0.2, 1.0], [-0.01, 1.0], True),  # left needs a_x <= -eps
        (0, [-0.5, 0.0], [-0.3, 0.0], True),
        (0, [-0.2, 0.0], [-0.2, 0.0], False),
        (1, [0.2, -4.0], [0.01, -3.0], True),  # keep: |a_x| <= eps; |a_y| <= a_y^b
        (1, [0.005, 2.0], [0.005, 2.0], False),
        (2, [0.0, 0.0], [0.01, 0.0], True),
        (2, [0.3, 3.0], [0.3, 3.0], False),
    ],
)
def test_parameters_are_projected_into_table_1(k, params, applied, projected):
    env = LaneChangeEnv(scenario=1, preset="paper")
    env.reset(seed=0)
    _, _, _, _, info = env.step((k, np.array(params)))
    assert info["applied_action"] == pytest.approx(applied)
    assert info["action_projected"] is projected
    assert info["vehicles"]["ax"][0, 0] == pytest.approx(applied[0])  # x is lateral


def test_reward_is_weighted_sum_of_terms():
    env = LaneChangeEnv(scenario=1, preset="paper")
    env.reset(seed=0)
    _, reward, _, _, info = env.step((2, np.array([0.3, 1.0])))
    terms = np.array([info["reward_terms"][n] for n in TERM_NAMES])
    assert reward == pytest.approx(terms @ weight_vector(env.cfg))
    # by hand at t = 0.1: ego at x = 1.8765, vx = 0.03, vy = 5.1; V1 50.01 m ahead
    assert info["reward_terms"]["safety_vehicles"] == 0.0
    assert info["reward_terms"]["safety_boundary"] == 0.0
    assert info["reward_terms"]["car_following"] == -20.0  # -(15 - 5.1)^2 < R^b
    assert info["reward_terms"]["lane_keeping"] == pytest.approx(-((1.8765 - 5.625) ** 2))
    assert info["reward_terms"]["lane_changing"] == 20.0


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_r3_floor_scale_in_the_env(backend):
    """The step of test_reward_is_weighted_sum_of_terms with R3's floor at 6 R^b = -120: -(15 - 5.1)^2."""
    env = LaneChangeEnv(scenario=1, preset="paper", config={"reward": {"car_following_bound_scale": 6.0}},
                        backend=backend)
    env.reset(seed=0)
    _, reward, _, _, info = env.step((2, np.array([0.3, 1.0])))
    assert info["reward_terms"]["car_following"] == pytest.approx(-(15.0 - 5.1) ** 2)
    assert info["reward_terms"]["lane_changing"] == 20.0  # R5 keeps |R^b|
    terms = np.array([info["reward_terms"][n] for n in TERM_NAMES])
    assert reward == pytest.approx(terms @ weight_vector(env.cfg))


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_r4_cap_in_the_env(backend):
    """The same step with R4 capped at 1.5 m: -min((1.8765 - 5.625)^2, 1.5^2) = -2.25."""
    env = LaneChangeEnv(scenario=1, preset="paper", config={"reward": {"lane_keeping_cap": 1.5}}, backend=backend)
    env.reset(seed=0)
    _, reward, _, _, info = env.step((2, np.array([0.3, 1.0])))
    assert info["reward_terms"]["lane_keeping"] == pytest.approx(-2.25)
    terms = np.array([info["reward_terms"][n] for n in TERM_NAMES])
    assert reward == pytest.approx(terms @ weight_vector(env.cfg))


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_r4_slope_in_the_env(backend):
    """The same step with R4's slope l = 0.5 m: -(3.7485^2 + 2 * 0.5 * 3.7485); capped at 1.5 m, -(2.25 + 1.5)."""
    offset = 5.625 - 1.8765
    for extra, expected in (({}, -(offset**2 + offset)), ({"lane_keeping_cap": 1.5}, -3.75)):
        env = LaneChangeEnv(scenario=1, preset="paper", config={"reward": {"lane_keeping_linear": 0.5, **extra}},
                            backend=backend)
        env.reset(seed=0)
        _, reward, _, _, info = env.step((2, np.array([0.3, 1.0])))
        assert info["reward_terms"]["lane_keeping"] == pytest.approx(expected)
        terms = np.array([info["reward_terms"][n] for n in TERM_NAMES])
        assert reward == pytest.approx(terms @ weight_vector(env.cfg))


def test_decision_steps_sum_rewards_over_physics_steps():
    fine = LaneChangeEnv(scenario=2, preset="paper")
    coarse = LaneChangeEnv(scenario=2, config={"dynamics": {"decision_steps": 5}}, preset="paper")
    fine.reset(seed=0)
    coarse.reset(seed=0)
    action = (2, np.array([0.2, 0.5]))
    total = sum(fine.step(action)[1] for _ in range(5))
    obs_c, reward_c, _, _, info = coarse.step(action)
    assert reward_c == pytest.approx(total)
    assert info["vehicles"]["x"].shape == (5, 5) and info["time"] == pytest.approx(0.5)
    assert obs_c == pytest.approx(fine.sim.obs[0])


def test_scale_output_switch():
    raw = LaneChangeEnv(scenario=1, preset="paper")
    scaled = LaneChangeEnv(scenario=1, config={"reward": {"scale_output": True}}, preset="paper")
    raw.reset(seed=0)
    scaled.reset(seed=0)
    r_raw, r_scaled = raw.step((1, np.zeros(2)))[1], scaled.step((1, np.zeros(2)))[1]
    assert r_scaled == pytest.approx(1e-3 * r_raw)


def test_normalised_observation():
    env = LaneChangeEnv(scenario=1, config={"observation": {"normalize": True}}, preset="paper")
    obs, _ = env.reset(seed=0)
    named = dict(zip(OBSERVATION_NAMES, obs.tolist()))
    assert named["V1.dy"] == pytest.approx(-50.0 / 200.0)
    assert named["dp_r"] == pytest.approx(1.875 / 7.5)
    assert env.observation_space.contains(obs)


@pytest.mark.parametrize("normalize", [False, True])
def test_ego_speed_observation_appends_the_egos_own_speeds(normalize):
    cfg = {"observation": {"ego_speed": True, "normalize": normalize}}
    env, plain = LaneChangeEnv(scenario=1, config=cfg, preset="default"), LaneChangeEnv(scenario=1, preset="default")
    names = observation_names(env.cfg)
    assert names[-2:] == ("v_x0", "v_y0") and len(names) == 26 and env.observation_space.shape == (26,)
    obs, _ = env.reset(seed=0)
    plain.reset(seed=0)
    scale = np.array([1.0, 20.0]) if normalize else np.ones(2)  # lateral_speed_max, longitudinal_speed_max
    assert obs[-2:] == pytest.approx(np.array([0.0, 5.0]) / scale)  # Table 3: the ego starts at 5 m/s
    # 5 physics steps of 0.1 s at a_x = 0.2, a_y = 0.5 m/s^2: v_x = 0.1 m/s, v_y = 5.25 m/s
    obs, *_ = env.step((2, np.array([0.2, 0.5])))
    obs_plain, *_ = plain.step((2, np.array([0.2, 0.5])))
    assert obs[-2:] == pytest.approx(np.array([0.1, 5.25]) / scale)
    if not normalize:
        assert obs[:24] == pytest.approx(obs_plain)  # the paper's 24 values are unchanged
    assert env.observation_space.contains(obs)


@pytest.mark.parametrize("backend", ["numba", "numpy"])
@pytest.mark.parametrize("normalize", [False, True])
def test_section_end_observation_appends_the_egos_distance_to_the_end(normalize, backend):
    cfg = {"observation": {"section_end": True, "ego_speed": True, "normalize": normalize}}
    env = LaneChangeEnv(scenario=1, config=cfg, preset="default", backend=backend)
    plain = LaneChangeEnv(scenario=1, preset="default", backend=backend)
    names = observation_names(env.cfg)
    assert names[-3:] == ("v_x0", "v_y0", "dp_e") and env.observation_space.shape == (27,)
    obs, _ = env.reset(seed=0)
    plain.reset(seed=0)
    length = env.cfg.road.section_length
    scale = length if normalize else 1.0
    assert obs[-1] == pytest.approx((length - 0.0) / scale)  # Table 3: the ego starts at y = 0
    # 5 physics steps of 0.1 s at a_y = 0.5 m/s^2 from 5 m/s: y_0 = 5 * 0.5 + 0.5 * 0.5 * 0.5^2 = 2.5625 m
    obs, *_ = env.step((2, np.array([0.2, 0.5])))
    obs_plain, *_ = plain.step((2, np.array([0.2, 0.5])))
    assert obs[-1] == pytest.approx((length - 2.5625) / scale, abs=1e-4)
    if not normalize:
        assert obs[:24] == pytest.approx(obs_plain)  # the paper's 24 values are unchanged
    assert env.observation_space.contains(obs)


@pytest.mark.parametrize("ego_speed", [False, True])
def test_section_end_alone_is_scaled_by_the_sections_length(ego_speed):
    """dp_e's scale and bound follow it wherever it sits after the 24 (observation.OPTIONAL_FEATURES)."""
    cfg = {"observation": {"section_end": True, "ego_speed": ego_speed, "normalize": True}}
    env = LaneChangeEnv(scenario=1, config=cfg, preset="default")
    assert len(extra_bounds(env.cfg)) == len(extra_names(env.cfg)) == 1 + 2 * ego_speed
    obs, _ = env.reset(seed=0)
    assert obs[-1] == pytest.approx(1.0)  # (L - y_0) / L at y_0 = 0
    # the Box's bound on dp_e: (L + perturb_position) / L, raw units over the scale
    length, slack = env.cfg.road.section_length, env.cfg.traffic.perturb_position
    assert env.observation_space.high[-1] == pytest.approx((length + slack) / length)


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_section_end_penalty_charges_the_offset_once_at_the_end(backend):
    """reward.section_end_penalty: on the step that reaches the section's end, and only there, the penalty is
    the weight times dp_c (the final observation's |x_0 - p_c*|); everything else is as without it."""
    charged = LaneChangeEnv(scenario=1, preset="default", config={"reward": {"section_end_penalty": -100.0}},
                            backend=backend)
    plain = LaneChangeEnv(scenario=1, preset="default", backend=backend)
    charged.reset(seed=0)
    plain.reset(seed=0)
    action = (1, np.array([0.0, 0.0]))  # keep lane 1 behind V1: the section ends with the ego off lane 2
    for step in range(400):
        obs, r, term, trunc, info = charged.step(action)
        obs_plain, r_plain, *_ , info_plain = plain.step(action)
        assert obs == pytest.approx(obs_plain)
        if term or trunc:
            break
        assert info["terminal_penalty"] == 0.0 and r == pytest.approx(r_plain)
    assert info["end_of_section"] and trunc and not term  # default: the end is a truncation
    dp_c = float(obs[22])  # S2's |x_0 - p_c*| at the end (Eq. 6)
    assert dp_c > 1.0  # lane 1 kept while lane 2 is ideal
    assert info["terminal_penalty"] == pytest.approx(-100.0 * dp_c)
    assert info["reward_total"] == pytest.approx(info_plain["reward_total"] - 100.0 * dp_c)


def test_same_seed_same_episode():
    def run(seed):
        env = LaneChangeEnv(scenario=4)
        env.reset(seed=seed, options={"perturb": True})
        env.action_space.seed(seed)
        out = []
        for _ in range(30):
            obs, r, term, trunc, _ = env.step(env.action_space.sample())
            out.append(np.append(obs, r))
            if term or trunc:
                break
        return np.array(out)

    assert np.array_equal(run(1), run(1))
    assert not np.array_equal(run(1), run(2))


def test_render_rgb_array():
    env = LaneChangeEnv(scenario=2, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    ego = np.all(frame == (220, 50, 40), axis=2)
    assert ego.sum() > 50  # the ego is drawn
    assert LaneChangeEnv(scenario=1).render() is None


def test_bad_render_mode():
    with pytest.raises(ValueError, match="render_mode"):
        LaneChangeEnv(render_mode="human")


def test_config_from_toml_file(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('preset = "paper"\n[reward.weights]\nlane_keeping = 6.0\n')
    env = gym.make(hybridlane.ENV_ID, scenario=1, config=str(path))
    assert env.unwrapped.cfg.reward.weights.lane_keeping == 6.0


def test_crossing_the_line_collects_positive_r5_then_zero(paper_env):
    env = paper_env(1)
    place(env, x=[3.0, 1.875, 5.625], y=[10.0, 50.0, 0.0], vx=[0.6, 0, 0])
    _, _, _, _, info = env.step((1, np.zeros(2)))
    assert info["reward_terms"]["lane_changing"] == 20.0  # towards the ideal lane 2
    place(env, x=[5.0, 1.875, 5.625], vx=[0.6, 0, 0])
    _, _, _, _, info = env.step((1, np.zeros(2)))
    assert info["reward_terms"]["lane_changing"] == 0.0  # in the ideal lane
    place(env, x=[3.0, 1.875, 5.625], vx=[-0.6, 0, 0])
    _, _, _, _, info = env.step((1, np.zeros(2)))
    assert info["reward_terms"]["lane_changing"] == -20.0  # away from it


def test_float32_action_at_a_bound_is_not_projected():
    env = LaneChangeEnv(scenario=1, preset="paper")
    env.reset(seed=0)
    _, _, _, _, info = env.step((2, np.array([0.3, 3.0], dtype=np.float32)))
    assert not info["action_projected"]


def test_reset_info_has_the_neighbours():
    _, info = LaneChangeEnv(scenario=1).reset(seed=0)
    assert info["neighbours"] == {"V1": 1, "V2": -1, "V3": -1, "V4": 2}


def test_comfort_weight_enters_the_total():
    plain = LaneChangeEnv(scenario=1, preset="paper")
    smooth = LaneChangeEnv(scenario=1, config={"reward": {"weights": {"comfort": 2.0}}}, preset="paper")
    plain.reset(seed=0)
    smooth.reset(seed=0)
    action = (1, np.array([0.0, 2.0]))
    _, r_plain, _, _, info_plain = plain.step(action)
    _, r_smooth, _, _, info = smooth.step(action)
    assert info_plain["reward_terms"]["comfort"] == pytest.approx(-4.0)  # reported even with weight 0
    assert r_smooth == pytest.approx(r_plain - 2.0 * 4.0)


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_time_gap_window_charges_only_near_the_end(backend):
    """reward.time_gap_window: the step of the test below, where the end comes first for the two vehicles at
    y 70.6 m and 6 m/s, (500 - 70.6) / 6 = 71.567 s ahead (the ego: 499.495 / 5.1 = 97.9 s). A window just
    beyond that charges the term as without a window; one just short of it charges nothing."""
    terms = {}
    for window in (0.0, 71.6, 71.5):
        env = LaneChangeEnv(scenario=2, preset="paper", backend=backend,
                            config={"reward": {"time_gap_cap": 10.0, "time_gap_window": window,
                                               "weights": {"time_gap": 2.0}}})
        env.reset(seed=0)
        _, reward, _, _, info = env.step((2, np.array([0.3, 1.0])))
        terms[window] = info["reward_terms"]["time_gap"]
        assert reward == pytest.approx(np.array([info["reward_terms"][n] for n in TERM_NAMES]) @ weight_vector(env.cfg))
    assert terms[71.6] == terms[0.0] == pytest.approx(-(abs((70.095 - 10.0) / (2.0 * 5.1) - 1.0) - 0.25))
    assert terms[71.5] == 0.0


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_time_gap_progress_is_the_hinges_rate_of_change(backend):
    """reward.time_gap_progress on the step below: the gap g = 70.095 m to V4 (6 m/s) opens at 6 - 5.1 =
    0.9 m/s, but the ego accelerates at 1 m/s^2, so e = (g - 10) / (2 * 5.1) - 1 changes at (0.9 * 5.1 -
    60.095 * 1.0) / (2 * 5.1^2) = -1.0670 1/s: the hinge shrinks, and the step pays p dt 1.0670 on top of
    the hinge itself (p 2, dt 0.1 s); in a window not yet open, that alone."""
    rate = (0.9 * 5.1 - 60.095 * 1.0) / (2.0 * 5.1**2)
    hinge = abs((70.095 - 10.0) / (2.0 * 5.1) - 1.0) - 0.25
    for window, expected in ((0.0, -hinge - 2.0 * 0.1 * rate), (71.5, -2.0 * 0.1 * rate)):
        env = LaneChangeEnv(scenario=2, preset="paper", backend=backend,
                            config={"reward": {"time_gap_cap": 10.0, "time_gap_progress": 2.0,
                                               "time_gap_window": window, "weights": {"time_gap": 2.0}}})
        env.reset(seed=0)
        _, reward, _, _, info = env.step((2, np.array([0.3, 1.0])))
        assert info["reward_terms"]["time_gap"] == pytest.approx(expected, rel=1e-6)
        assert reward == pytest.approx(np.array([info["reward_terms"][n] for n in TERM_NAMES]) @ weight_vector(env.cfg))


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_time_gap_progress_sums_to_the_error_it_removes(backend):
    """Over a catch-up the shaping telescopes (potential-based): in scenario 2 the ego, in lane 1, accelerates
    at 0.5 m/s^2 towards its ideal lane's leader V4 (6 m/s); the progress parts summed over the steps equal p
    times the hinge's drop, up to the rate's Euler error (dt 0.1 s)."""
    cfg = {"reward": {"time_gap_cap": 10.0, "weights": {"time_gap": 1.0}}}
    plain = LaneChangeEnv(scenario=2, preset="paper", backend=backend, config=cfg)
    shaped = LaneChangeEnv(scenario=2, preset="paper", backend=backend,
                           config={"reward": {**cfg["reward"], "time_gap_progress": 1.0}})
    plain.reset(seed=0)
    shaped.reset(seed=0)
    hinges, progress = [], 0.0
    for _ in range(40):  # 4 s at a_y 0.5 m/s^2 in lane 1: v_y0 5 -> 7 m/s, past V4's 6 m/s
        *_, info_plain = plain.step((2, np.array([0.0, 0.5])))
        *_, info = shaped.step((2, np.array([0.0, 0.5])))
        hinges.append(-info_plain["reward_terms"]["time_gap"])
        progress += info["reward_terms"]["time_gap"] - info_plain["reward_terms"]["time_gap"]
    assert hinges[-1] < hinges[0] - 1.0  # the catch-up removes more than 1 of the error
    assert progress == pytest.approx(hinges[0] - hinges[-1], rel=0.05)


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_time_gap_term_measures_the_ideal_lanes_leader(backend):
    """Scenario 2, the step above: the ego (lane 1, y 0.505 m, 5.1 m/s) has lane 2 as its ideal lane, whose
    leader is 70.6 - 0.505 m ahead: T = (70.095 - 10) / 5.1 s, |T / 2 - 1| - 0.25 = 4.642 (cap raised to 10)."""
    env = LaneChangeEnv(scenario=2, preset="paper", backend=backend,
                        config={"reward": {"time_gap_cap": 10.0, "weights": {"time_gap": 2.0}}})
    env.reset(seed=0)
    _, reward, _, _, info = env.step((2, np.array([0.3, 1.0])))
    assert info["ideal_lane"] == 2 and info["vehicles"]["lane"][0, 0] == 1
    expected = abs((70.095 - 10.0) / (2.0 * 5.1) - 1.0) - 0.25
    assert info["reward_terms"]["time_gap"] == pytest.approx(-expected)
    terms = np.array([info["reward_terms"][n] for n in TERM_NAMES])
    assert reward == pytest.approx(terms @ weight_vector(env.cfg))
