"""The agent issue's criteria (experiments/criteria.py) on synthetic episodes with known answers."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from hybridlane.config import preset
from hybridlane.experiments import criteria
from hybridlane.experiments.evaluate import EvaluationResult
from hybridlane.experiments.record import EpisodeTable

CFG = preset("default")
L = CFG.road.lane_width
TAU, D_S = CFG.reward.tau, CFG.reward.standstill_distance
DT = 0.1


def episode(others, duration=40.0, ego_speed=10.0, change_at=3.0, change_s=2.0, final_offset=0.0,
            ideal=lambda t: np.full(t.shape, 2.0), ego_y0=0.0):
    """The ego drives at ``ego_speed`` from y = ``ego_y0`` in lane 1 and moves to lane 2's centre
    (+ ``final_offset``) over ``change_s`` from ``change_at`` (its centre crosses the lane line
    half way); ``others``: (lane, y0, speed) of V1, V2, ... at constant speed in their lanes."""
    t = np.arange(0.0, duration + DT / 2, DT)
    frac = np.clip((t - change_at) / change_s, 0.0, 1.0)
    x0 = 0.5 * L + frac * (L + final_offset)
    cols = {"x": [x0], "y": [ego_y0 + ego_speed * t], "vy": [np.full(t.shape, ego_speed)]}
    for lane, y0, v in others:
        cols["x"].append(np.full(t.shape, (lane - 0.5) * L))
        cols["y"].append(y0 + v * t)
        cols["vy"].append(np.full(t.shape, float(v)))
    vehicles = {k: np.stack(v, axis=1) for k, v in cols.items()}
    vehicles["vx"] = np.gradient(vehicles["x"], DT, axis=0)
    vehicles["ax"] = vehicles["ay"] = np.zeros_like(vehicles["x"])
    vehicles["lane"] = 1 + (vehicles["x"] >= L).astype(int)  # Eq. 5
    return EpisodeTable.from_arrays(0, t, vehicles, {"ideal_lane": ideal(t)})


S1 = [(1, 300.0, 5.0), (2, 0.0, 5.0)]  # V1 far ahead in lane 1, V2 level with the ego in lane 2
PASSING = ("safe", "lanes", "no_lingering", "v2")


def test_one_change_ahead_of_v2_passes():
    c = criteria.episode_checks(episode(S1), 1, CFG)
    assert all(c[name] for name in PASSING), c
    assert c["lanes_entered"] == (2,) and c["change_times"] == (pytest.approx(4.0),)
    assert c["v2_relation"] == "ahead" and c["v2_dy"] == pytest.approx(20.0)  # 40 m against 20 m at 4 s
    assert c["time_gap"] is None  # scenario 1 has no settled-follower criterion
    assert c["linger_s"] == pytest.approx(4.0)


def test_merging_behind_v2_passes_and_alongside_fails():
    behind = criteria.episode_checks(episode([(1, 300.0, 5.0), (2, 30.0, 10.0)]), 1, CFG)
    assert behind["v2_relation"] == "behind" and behind["v2"] and behind["safe"]
    alongside = criteria.episode_checks(episode([(1, 300.0, 5.0), (2, 2.0, 9.5)]), 1, CFG)  # 0 m apart at 4 s
    assert alongside["alongside"] and not alongside["v2"]


def test_lingering_20_s_fails_3():
    c = criteria.episode_checks(episode(S1, change_at=19.0), 1, CFG)
    assert c["linger_s"] == pytest.approx(20.0) and not c["no_lingering"]
    assert c["safe"] and c["lanes"] and c["v2"]


def test_a_spell_ended_by_the_ideal_lane_switching_back_counts():
    ideal = lambda t: np.where((t >= 10.0) & (t < 30.0), 2.0, 1.0)  # lane 2 ideal for 20 s, never taken
    c = criteria.episode_checks(episode(S1, change_at=1e9, ideal=ideal), 1, CFG)
    assert c["linger_s"] == pytest.approx(20.0) and not c["no_lingering"]


def test_ending_half_a_metre_off_centre_fails_2():
    c = criteria.episode_checks(episode(S1, final_offset=0.5), 1, CFG)
    assert c["final_offset"] == pytest.approx(0.5) and not c["lanes"]
    assert c["safe"] and c["no_lingering"] and c["v2"]
    assert criteria.episode_checks(episode(S1, final_offset=0.2), 1, CFG)["lanes"]


def test_scenario_3_expects_a_change_back():
    c = criteria.episode_checks(episode(S1), 3, CFG)
    assert not c["lanes"]  # one change where scenario 3 expects two


def s2(gap):
    """Scenario 2's five vehicles with the ego settling at 6 m/s a centre gap ``gap`` behind V4."""
    return [(1, 400.0, 5.0), (2, -5.0, 3.0), (1, gap, 6.0), (2, gap, 6.0)]


def test_settled_follower_at_tau_passes_5_and_at_twice_tau_fails():
    at_tau = criteria.episode_checks(episode(s2(TAU * 6.0 + D_S), ego_speed=6.0), 2, CFG)
    assert at_tau["time_gap"] and at_tau["time_gap_mean"] == pytest.approx(TAU)
    assert all(at_tau[name] for name in PASSING), at_tau
    slow = criteria.episode_checks(episode(s2(2 * TAU * 6.0 + D_S), ego_speed=6.0), 2, CFG)
    assert slow["time_gap_mean"] == pytest.approx(2 * TAU) and slow["time_gap"] is False
    edge = criteria.episode_checks(episode(s2(1.3 * TAU * 6.0 + D_S), ego_speed=6.0), 4, CFG)
    assert edge["time_gap"] is False  # 30% over tau


def test_time_gap_fails_without_a_leader():
    c = criteria.episode_checks(episode([(1, 400.0, 5.0), (2, -5.0, 3.0), (1, 40.0, 6.0), (2, -20.0, 6.0)],
                                        ego_speed=6.0), 2, CFG)
    assert np.isnan(c["time_gap_mean"]) and c["time_gap"] is False


def test_collision_fails_1():
    c = criteria.episode_checks(episode([(1, 10.0, 5.0), (2, 0.0, 5.0)]), 1, CFG)  # runs into V1 at 2 s
    assert c["collision"] and not c["safe"]
    clean = criteria.episode_checks(episode(S1), 1, CFG, row={"collision": 1.0, "boundary_exit": 0.0})
    assert not clean["safe"]  # the evaluation's flags, when given, are the ones used


def test_boundary_exit_fails_1():
    c = criteria.episode_checks(episode(S1, final_offset=L / 2), 1, CFG)  # ends on the right edge
    assert c["boundary_exit"] and not c["safe"]


# -- over an evaluation ---------------------------------------------------------------------------
def result(tables, comfort, ittc, seed=1000):
    rows = [{"episode": i, "perturbed": i > 0, "collision": 0.0, "boundary_exit": 0.0} for i in range(len(tables))]
    summary = {"scenario": 1, "episodes": len(tables) - 1, "seed": seed,
               "metrics": {"comfort": {"mean": comfort}, "max_inverse_ttc": {"mean": ittc}}}
    return EvaluationResult(summary=summary, per_episode=rows, tables=list(tables), config=CFG)


def test_check_criteria_counts_and_compares():
    policy = result([episode(S1), episode(S1, change_at=19.0), episode(S1, final_offset=0.5)], 0.2, 0.05)
    mobil = result([episode(S1)] * 3, 0.3, 0.10)
    out = criteria.check_criteria(policy, mobil, 1, CFG)
    c = out["criteria"]
    assert out["episodes"] == 3 and not out["holds"]
    assert (c["safe"]["passed"], c["safe"]["holds"]) == (3, True)
    assert (c["no_lingering"]["passed"], c["no_lingering"]["holds"]) == (2, False)
    assert c["no_lingering"]["max_linger_s"] == pytest.approx(20.0)
    assert (c["lanes"]["passed"], c["lanes"]["holds"]) == (2, False)
    assert c["v2"]["ahead"] == 3 and c["v2"]["alongside"] == 0
    assert c["time_gap"]["holds"] is None
    assert c["comparison"]["holds"] and c["comparison"]["baseline_comfort"] == 0.3
    worse = criteria.check_criteria(result(policy.tables, 0.2, 0.2), mobil, 1, CFG)["criteria"]["comparison"]
    assert not worse["holds"]  # lower comfort but higher inverse TTC
    good = criteria.check_criteria(result([episode(S1)] * 2, 0.2, 0.05), result([episode(S1)] * 2, 0.3, 0.1), 1, CFG)
    assert good["holds"]
    table = criteria.criteria_table([{"controller": "mpdqn-default", **out}])
    assert "| mpdqn-default | 1 | 3/3 | **2/3** | **2/3** | 3/3 (3 ahead, 0 behind, 0 alongside) | – | yes" in table
    assert "longest spell off the ideal lane 20 s" in criteria.details_table(out)


def test_misses_table_lists_each_missing_episode_and_how():
    """The episodes that miss criteria 1-5, each with what it misses and the numbers behind it."""
    policy = result([episode(S1), episode(S1, change_at=19.0), episode(S1, final_offset=0.5)], 0.2, 0.05)
    out = criteria.check_criteria(policy, result([episode(S1)] * 3, 0.3, 0.10), 1, CFG)
    rows = [line for line in criteria.misses_table(out).splitlines() if line.startswith("| ") and line[2].isdigit()]
    assert [r.split(" | ")[0] for r in rows] == ["| 1", "| 2"]  # the unperturbed episode 0 passes
    assert "no_lingering" in rows[0] and "20.0" in rows[0]  # the 20 s spell off the ideal lane
    assert "lanes" in rows[1] and "0.500" in rows[1] and "ahead" in rows[1]  # ends 0.5 m off centre
    assert rows[1].endswith("| - |")  # no settled time gap outside scenarios 2 and 4
    assert "and 1 more" in criteria.misses_table(out, limit=1)
    good = criteria.check_criteria(result([episode(S1)] * 2, 0.2, 0.05), result([episode(S1)] * 2, 0.3, 0.1), 1, CFG)
    assert criteria.misses_table(good) == "Every episode passes criteria 1-5."


def test_check_criteria_needs_every_table_and_the_same_episodes():
    policy = result([episode(S1)] * 2, 0.2, 0.05)
    with pytest.raises(ValueError, match="different episodes"):
        criteria.check_criteria(policy, result([episode(S1)] * 2, 0.3, 0.1, seed=1), 1, CFG)
    trimmed = result([episode(S1)] * 2, 0.2, 0.05)
    trimmed.tables = trimmed.tables[:1]
    with pytest.raises(ValueError, match="keep_tables=True"):
        criteria.check_criteria(trimmed, result([episode(S1)] * 2, 0.3, 0.1), 1, CFG)


def test_attach_checks_keeps_the_counts_and_drops_the_tables():
    policy = result([episode(S1), episode(S1, change_at=19.0)], 0.2, 0.05)
    mobil = result([episode(S1)] * 2, 0.3, 0.1)
    before = criteria.check_criteria(policy, mobil, 1, CFG)
    criteria.attach_checks(policy, 1)
    assert len(policy.tables) == 1
    after = criteria.check_criteria(policy, mobil, 1, CFG)
    assert criteria.criteria_table([after]) == criteria.criteria_table([before])
    assert after["criteria"]["no_lingering"] == before["criteria"]["no_lingering"]


def test_the_tool_prints_the_table(capsys):
    path = Path(__file__).resolve().parents[1] / "tools" / "criteria.py"
    spec = importlib.util.spec_from_file_location("criteria_tool", path)
    tool = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tool)
    assert tool.main(["pretrained:s1", "--scenario", "1", "--episodes", "1", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "| 1. no collision, no exit | 2/2 |" in out and "6. below MOBIL+IDM" in out


def test_greedy_check_counts_the_spells_criteria_counts():
    """train.greedy_episode and episode_checks agree on lingering, a spell that the ideal lane's
    switching back ends included: the ego speeds up past V2 (lane 2 ideal), then brakes until V2
    draws ahead and, with ties of Eq. 7 going to the current lane, lane 1 is ideal again."""
    from hybridlane.config import with_overrides
    from hybridlane.envs import LaneChangeEnv
    from hybridlane.experiments.record import record_episode
    from hybridlane.experiments.checks import greedy_episode

    cfg = with_overrides(preset("paper"), ["reward.ideal_lane_tie=current"])  # one physics step per decision

    class SpeedUpThenBrake:
        decision_steps = 1

        def reset(self):
            pass

        def act(self, obs, info):
            return 1, np.array([0.0, 0.5 if info["time"] < 4.0 else -1.0])

    greedy = greedy_episode(SpeedUpThenBrake(), 1, cfg)
    checks = criteria.episode_checks(record_episode(LaneChangeEnv(1, cfg), SpeedUpThenBrake(), 0, False), 1, cfg)
    assert greedy["lanes"] == () and checks["lanes_entered"] == ()
    assert checks["linger_s"] > 5.0  # lane 2 was ideal for seconds, then lane 1 again
    assert greedy["linger_s"] == pytest.approx(checks["linger_s"])
