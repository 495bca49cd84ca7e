"""The diagnostic scripts under tools/ (ittc_peaks.py, reward_terms.py, s4_plan.py, s4_clone.py,
tune_scripted_pass.py) on real episodes."""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

from hybridlane.baselines import MobilIdmController
from hybridlane.config import preset
from hybridlane.envs.lane_change import LaneChangeEnv
from hybridlane.experiments import metrics
from hybridlane.experiments.evaluate import evaluation_config
from hybridlane.experiments.record import record_episode
from hybridlane.sim.rewards import TERM_NAMES

TOOLS = Path(__file__).resolve().parents[1] / "tools"


def _tool(name):
    spec = importlib.util.spec_from_file_location(name, TOOLS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # as an import does (dataclasses look their module up there)
    spec.loader.exec_module(module)
    return module


def test_ittc_peak_is_the_metrics_maximum_and_names_its_case():
    """MOBIL+IDM's scenario-1 peak is V1's longitudinal case (docs/research-log.md): the value is Table 4's."""
    cfg = evaluation_config(MobilIdmController(preset("default")), preset("default"))  # it acts every physics step
    table = record_episode(LaneChangeEnv(1, cfg), MobilIdmController(cfg), seed=3, perturb=True)
    p = _tool("ittc_peaks").peak(table, cfg)
    assert p["value"] == pytest.approx(metrics.max_inverse_ttc(table, cfg), rel=1e-12)
    assert (p["vehicle"], p["case"]) == ("V1", "lon")
    assert abs(p["dx"]) < cfg.reward.delta_1 and p["dy"] < 0  # V1 ahead, within delta_1 laterally
    assert p["value"] == pytest.approx(-p["dvy"] / p["dy"], rel=1e-9)  # closing speed over the gap


def test_reward_terms_sum_to_the_return(capsys):
    """Each printed weighted term sum; together they are the episode's return (MOBIL+IDM: no terminal penalty)."""
    assert _tool("reward_terms").main(["--scenario", "1", "--episodes", "2", "mobil-idm"]) == 0
    row = capsys.readouterr().out.strip().splitlines()[-1].strip("| ").split(" | ")
    assert row[0] == "mobil-idm"
    terms, ret = np.array(row[1:-1], float), float(row[-1])
    assert len(terms) == len(TERM_NAMES) and abs(terms.sum() - ret) <= len(TERM_NAMES)  # each cell rounded to a unit
    assert terms[3] < -1000  # R4 charges the time in lane 1 while lane 2 is ideal


@pytest.fixture(scope="module")
def s4_plan_replayed():
    """tools/s4_plan.py's plan of tools/criteria.py's first perturbed scenario-4 start, and its replay."""
    from hybridlane.experiments.evaluate import episode_seeds
    from hybridlane.experiments.record import record_batch

    plan = _tool("s4_plan")
    cfg, cap = preset("default"), 0.09
    seed = episode_seeds(1000, 1)[1]
    mobil = MobilIdmController(cfg)
    start = record_episode(LaneChangeEnv(4, evaluation_config(mobil, cfg)), mobil, seed=seed, perturb=True)
    best = plan.plan_episode(((start.pivot("x"), start.pivot("y"), start.pivot("vx"), start.pivot("vy")), cfg, cap))
    assert best is not None
    (table,) = record_batch(cfg, 4, plan.PlannedManoeuvre(cfg, [best[4]], [best[3]]), [seed], [True])
    return {"cfg": cfg, "cap": cap, "start": start, "best": best, "table": table}


def test_s4_plan_replays_as_planned_and_passes_criteria_1_to_5(s4_plan_replayed):
    """A scenario-4 plan (tools/s4_plan.py) replayed on the simulation core: the comfort C the programme
    minimised is the one metrics.py measures (the plan's kinematics are Eq. 3-4's), the inverse TTC stays
    within the cap, and criteria 1-5 hold on that start (docs/research-log.md, session 11)."""
    from hybridlane.experiments.criteria import episode_checks

    cfg, cap, table = s4_plan_replayed["cfg"], s4_plan_replayed["cap"], s4_plan_replayed["table"]
    cost = s4_plan_replayed["best"][0]
    assert table.pivot("y").shape == s4_plan_replayed["start"].pivot("y").shape  # the same length: no early end
    assert metrics.comfort(table) == pytest.approx(cost, rel=1e-6)
    assert metrics.max_inverse_ttc(table, cfg) <= cap + 1e-6
    checks = episode_checks(table, 4, cfg)
    assert all(checks[name] for name in ("safe", "lanes", "no_lingering", "v2", "time_gap"))
    assert checks["v2_relation"] == "ahead"


def test_s4_clone_relabel_from_a_plans_state_gives_the_rest_of_the_plan(s4_plan_replayed):
    """DAgger's label (tools/s4_clone.py relabel) is the programme solved from a visited state along the path
    taken. On the plan's own replay it must give the plan's remaining commands (the tail of an optimal plan
    is optimal from where it stands), at tier 0 (the plans' own constraints)."""
    clone = _tool("s4_clone")
    cfg, table, best = s4_plan_replayed["cfg"], s4_plan_replayed["table"], s4_plan_replayed["best"]
    traffic = tuple(table.pivot(name) for name in ("x", "y", "vx", "vy"))
    band = clone.s4_plan.TIME_GAP_TOLERANCE - clone.s4_plan.EDGE
    decision = 6  # 3 s: before the lane change and the crossing
    u, tier = clone.relabel_state(traffic, decision * cfg.dynamics.decision_steps, cfg,
                                  clone.Labeller(cap=s4_plan_replayed["cap"], band=band, soft=0.0))
    assert tier == 0
    np.testing.assert_allclose(u, best[3][decision:], atol=2e-3)
    assert np.abs(best[3][decision:]).max() > 0.2  # not a trivial (all-zero) tail


def test_s4_clone_relabel_tracking_and_settled_window_shape_the_label(s4_plan_replayed):
    """relabel's ``track`` (the soft term in tier 0 too) brings the labelled settled gap nearer tau v than the
    plans' band alone does, and ``settled_s`` holds the band over a longer window than criterion 5's."""
    clone = _tool("s4_clone")
    plan = clone.s4_plan
    cfg, table = s4_plan_replayed["cfg"], s4_plan_replayed["table"]
    traffic = tuple(table.pivot(name) for name in ("x", "y", "vx", "vy"))
    band = plan.TIME_GAP_TOLERANCE - plan.EDGE
    s0 = 6 * cfg.dynamics.decision_steps
    tail = tuple(arr[s0:] for arr in traffic)
    maps = plan.horizon_maps(tail[0].shape[0] - 1, cfg)
    t = np.arange(traffic[0].shape[0])[s0:] * cfg.dynamics.dt
    cap = s4_plan_replayed["cap"]

    def deviation(u, window_s):  # tau v - (d - d_s) [m] over the last window_s seconds, under the label u
        g_mat, g_vec = plan.time_gap_rows(tail, maps, cfg, 1.0)
        return (g_mat @ u + g_vec)[t >= t[-1] - window_s]

    plain, tier = clone.relabel_state(traffic, s0, cfg, clone.Labeller(cap=cap, band=band, soft=0.0))
    tracked, tier_tracked = clone.relabel_state(traffic, s0, cfg, clone.Labeller(cap=cap, band=band, soft=0.0,
                                                                                  track=0.05))
    assert tier == tier_tracked == 0
    settled = plan.SETTLED_S
    assert np.mean(deviation(tracked, settled) ** 2) < 0.5 * np.mean(deviation(plain, settled) ** 2)
    longer, tier_longer = clone.relabel_state(traffic, s0, cfg, clone.Labeller(cap=cap, band=band, soft=0.0,
                                                                                settled_s=settled + 5))
    assert tier_longer == 0
    v = tail[3][0, 0] + maps[1] @ longer  # the ego's speed under the label (Eq. 3)
    gap = deviation(longer, settled + 5)
    tau_v = cfg.reward.tau * v[t >= t[-1] - settled - 5]
    assert np.all(np.abs(gap) <= band * tau_v + 1e-6)  # within the band over the longer window
    assert np.any(np.abs(deviation(plain, settled + 5)) > band * tau_v)  # which the plain label is not


def test_s4_clone_labeller_settles_from_the_crossing_or_the_window_whichever_is_first():
    """Labeller.settled_steps: criterion 5's last seconds, and with ``settle_after`` every step from that
    long after the lane crossing too (the crossing is in the state; the episode's end is not)."""
    clone = _tool("s4_clone")
    t = np.arange(401) * 0.1  # a 40 s episode
    plain = clone.Labeller().settled_steps(t, cross=100)
    assert t[plain].min() == pytest.approx(40.0 - clone.SETTLED_S)
    early = clone.Labeller(settle_after=12.0).settled_steps(t, cross=100)  # crossing at 10 s
    assert t[early].min() == pytest.approx(22.0) and early[t >= 22.0 - 1e-9].all()
    late = clone.Labeller(settle_after=20.0).settled_steps(t, cross=100)  # 30 s: the window begins first
    np.testing.assert_array_equal(late, plain)
    np.testing.assert_array_equal(clone.Labeller(settle_after=12.0).settled_steps(t, cross=None), plain)


def test_s4_clone_fits_demonstrated_commands_and_lane_decisions():
    """tools/s4_clone.py clone: the actor's regression lands each command in its k's range of Table 1 and the
    critic's large-margin loss makes the greedy k the demonstrated one, on a synthetic rule (fresh networks of
    another width, ``clone --fresh``, fitted with the cosine decay of ``--decay``)."""
    import jax

    from hybridlane.agents.policy import Policy, build_agent

    clone = _tool("s4_clone")
    rng = np.random.default_rng(0)
    cfg = preset("default")
    agent = build_agent(cfg)
    start = agent.init(jax.random.key(0))
    policy = clone.fresh_policy(Policy(cfg, start.actor, start.critic, scenario=4, agent=agent),
                                ["agent.hidden_size=96"], seed=0)
    assert policy.config.agent.hidden_size == 96 and cfg.agent.hidden_size != 96
    assert {np.shape(leaf)[-1] for leaf in jax.tree.leaves(policy.actor_params)} >= {96}
    obs = policy.agent.obs_scale * rng.normal(size=(2000, 24)).astype(np.float32)
    rule = np.asarray(obs[:, 1] / policy.agent.obs_scale[1])  # a standardised feature decides
    k = np.where(rule > 0.3, 2, 1).astype(np.int32)
    a = np.stack([np.where(k == 2, 0.2, 0.0), 0.8 * np.tanh(rule)], 1).astype(np.float32)  # (a_x, a_y), m/s^2
    demos = {"obs": obs, "k": k, "a": a, "step": np.arange(len(k)), "episode": np.zeros(len(k), int)}
    before = policy.act_batch(obs)
    policy = clone.clone(policy, [demos], [], steps=1500, lr=2e-3, margin=0.05, drop_last_s=0.0, keep_tiers=(),
                         seed=0, log=None, decay=True)
    k_got, a_got = policy.act_batch(obs)
    assert (before[0] == k).mean() < 0.8 and (k_got == k).mean() > 0.95
    assert np.sqrt(np.mean((a_got[:, 1] - a[:, 1]) ** 2)) < 0.1  # a_y, against a spread of 0.5
    assert np.abs(a_got[k_got == 2, 0] - 0.2).mean() < 0.05  # a_x inside k = 2's range (0.01, 0.3]


def test_s4_clone_anchor_keeps_the_starts_lateral_control_at_relabelled_states():
    """clone --anchor: fitting relabelled a_y alone moves the actor's a_x and, through it, the greedy k; with
    the start's own k and a_x fitted at those states as well, both stay where the start had them."""
    import jax

    from hybridlane.agents.policy import Policy, build_agent

    clone = _tool("s4_clone")
    cfg = preset("default")
    agent = build_agent(cfg)

    def start():
        networks = agent.init(jax.random.key(1))
        return Policy(cfg, networks.actor, networks.critic, scenario=4, agent=agent)

    rng = np.random.default_rng(0)
    obs = agent.obs_scale * rng.normal(size=(1000, 24)).astype(np.float32)
    labels = {"obs": obs, "a_y": (1.5 * np.tanh(obs[:, 1] / agent.obs_scale[1])).astype(np.float32),
              "tier": np.zeros(len(obs), np.int32)}
    k0, a0 = start().act_batch(obs)
    drift = {}
    for anchor in (False, True):
        fitted = clone.clone(start(), [], [labels], steps=600, lr=1e-3, margin=0.05, drop_last_s=0.0,
                             keep_tiers=(0,), seed=0, log=None, anchor=anchor)
        k, a = fitted.act_batch(obs)
        assert np.sqrt(np.mean((a[:, 1] - labels["a_y"]) ** 2)) < 0.1  # a_y fitted either way (spread ~1)
        drift[anchor] = ((k != k0).mean(), np.abs(a[:, 0] - a0[:, 0]).mean())
    assert drift[False][0] > 0.01 and drift[False][1] > 0.01  # without the anchor the lateral part moves
    assert drift[True][0] < 0.2 * drift[False][0] and drift[True][1] < 0.2 * drift[False][1]


@pytest.mark.parametrize("name, argv", [
    ("criteria", ["no-such-run", "--scenario", "1"]),
    ("ittc_peaks", ["no-such-run", "--scenario", "1"]),
    ("reward_terms", ["--scenario", "1", "no-such-run"]),
    ("reward_terms", ["--scenario", "1", "mobil-idm", "--set", "reward.no_such_field=1"]),
    ("s4_clone", ["relabel", "--policy", "no-such-run", "--out", "unwritten.npz"]),
])
def test_tools_say_a_bad_policy_or_config_in_one_line(name, argv, capsys, tmp_path, monkeypatch):
    """As the CLI does (hybridlane.cli.run_tool): exit status 2, one line on stderr, nothing written."""
    from hybridlane.cli import run_tool

    monkeypatch.chdir(tmp_path)
    assert run_tool(_tool(name).main, f"{name}.py", argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"{name}.py: error: ") and "\n" not in err and "Traceback" not in err
    assert not any(tmp_path.iterdir())


def test_s4_plan_rank_weights_solves_the_margin_lp_by_hand():
    """rank_weights (tools/s4_plan.py --rank-against): the plans' margin over another controller is linear in
    the free weights and the terminal penalty, so on a hand-built case the LP's optimum is at known bounds."""
    plan = _tool("s4_plan")
    from hybridlane.sim.rewards import TERM_NAMES, weight_vector

    weights = weight_vector(preset("default"))
    comfort = TERM_NAMES.index("comfort")
    plan_terms, other_terms = np.zeros(len(TERM_NAMES)), np.zeros(len(TERM_NAMES))
    plan_terms[comfort], other_terms[comfort] = -10.0, -20.0  # the plan is smoother
    # the other ends every episode in an exit: margin = 10 w_comfort - 1 x penalty, largest at both bounds
    text = plan.rank_weights({"plan": (plan_terms, 0.0), "other": (other_terms, 1.0)}, weights)
    high_comfort, low_penalty = plan.WEIGHT_BOUNDS["comfort"][1], plan.PENALTY_BOUNDS[0]
    assert f"comfort {high_comfort:.3g}" in text and "ranks the plans first" in text
    assert f"margin {10 * high_comfort - low_penalty:.0f}" in text
    other_terms[comfort] = 0.0  # now the other is smoother and never fails: no weights rank the plan first
    text = plan.rank_weights({"plan": (plan_terms, 0.0), "other": (other_terms, 0.0)}, weights)
    assert "cannot rank the plans first" in text and "comfort 0," in text


def test_s4_clone_refuses_demonstrations_of_another_width(tmp_path, capsys):
    """The shipped s4 observes 25 values (the section's end); 24-value demonstrations are a one-line error."""
    from hybridlane.cli import run_tool

    clone = _tool("s4_clone")
    demos = tmp_path / "demos.npz"
    np.savez(demos, obs=np.zeros((4, 24), np.float32), k=np.zeros(4, np.int32), u=np.zeros((4, 2), np.float32),
             step=np.arange(4), episode=np.zeros(4, np.int64))
    out = tmp_path / "clone.msgpack"
    rc = run_tool(clone.main, "s4_clone.py", ["clone", "--demos", str(demos), "--steps", "1", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "its states have 24 values" in err and "observes 25" in err
    assert not out.exists()


def test_tune_scripted_pass_ranks_plans_below_mobil_idm_first(capsys):
    """tools/tune_scripted_pass.py: every row's counts are within the starts, and
    a plan below MOBIL+IDM on both measures ranks above any that is not; the best prints as --set lines
    that the configuration takes."""
    from hybridlane.config import with_overrides

    tool = _tool("tune_scripted_pass")
    assert tool.main(["--plans", "4", "--refine", "2", "--starts", "4"]) == 0
    out = capsys.readouterr().out.splitlines()
    ref_c, ref_i = (float(v) for v in out[0].split(": C ")[1].replace(", max ITTC", "").split())
    rows = [line.strip("| ").split(" | ") for line in out if line.startswith("| ") and line.split(" | ")[0][2:3].isdigit()]
    assert len(rows) == 6
    below = [float(r[1]) < ref_c and float(r[2]) < ref_i for r in rows]
    assert below == sorted(below, reverse=True)
    for r in rows:
        normal, wide = (int(v) for v in r[0].split(" + "))
        assert 0 <= normal <= 5 and 0 <= wide <= 4
    sets = out[-1].split("--set ")[1:]
    cfg = with_overrides(preset("default"), [s.strip() for s in sets])
    column = 5 + list(tool.BOX).index("pass_distance")  # after the counts, C, ITTC and the wide starts' two
    assert cfg.scripted_pass.pass_distance == pytest.approx(float(rows[0][column]))
