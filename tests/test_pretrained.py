"""The shipped policies (``pretrained:sN``) against the agent issue's criteria.

Each shipped policy is evaluated on its scenario's unperturbed episode and 20 perturbed
ones (the evaluation command's perturbations), beside MOBIL+IDM on the same episodes, and
checked with ``criteria.check_criteria`` (experiments/criteria.py defines each criterion).
"""

import json
from importlib import resources

import pytest

from hybridlane.experiments.criteria import check_criteria
from hybridlane.experiments.evaluate import evaluate, make_controller
from hybridlane.config import preset
from hybridlane.experiments.checks import EXPECTED_LANES  # lanes entered, in order, per scenario

MANIFEST = resources.files("hybridlane").joinpath("pretrained", "MANIFEST.json")
NAMES = sorted(json.loads(MANIFEST.read_text())) if MANIFEST.is_file() else []
SHIPPED = [n for n in NAMES if "-" not in n]  # the default preset's, sN
PAPER = [n for n in NAMES if n.endswith("-paper")]  # the paper preset's, sN-paper: shown to fail, not checked
EPISODES = 20


def _evaluate(spec, scenario):
    controller = make_controller(spec, scenario, preset("default"))
    cfg = getattr(controller, "config", preset("default"))
    return evaluate(controller, scenario, EPISODES, 1000, cfg, progress=False, keep_tables=True)


@pytest.fixture(scope="module")
def results():
    """scenario -> check_criteria of the shipped policy against MOBIL+IDM."""
    out = {}
    for name in SHIPPED:
        scenario = int(name[1:])
        out[scenario] = check_criteria(_evaluate(f"pretrained:{name}", scenario), _evaluate("mobil-idm", scenario),
                                       scenario)
    return out


def test_something_is_shipped():
    assert SHIPPED, "no pretrained policy is shipped"
    for name in SHIPPED:
        entry = json.loads(MANIFEST.read_text())[name]
        assert {"command", "seed", "package_version", "episodes"} <= set(entry)
        assert resources.files("hybridlane").joinpath("pretrained", f"{name}.msgpack").is_file()


@pytest.mark.parametrize("name", PAPER)
def test_the_paper_presets_policies_are_the_paper_preset(name):
    """``pretrained:sN-paper``: what ``reproduce`` trained with ``--presets paper`` (Table 4's paper row under
    ``--pretrained``), with the paper preset's decision step, discount and algorithm."""
    from hybridlane.agents.policy import load_policy

    entry = json.loads(MANIFEST.read_text())[name]
    assert entry["preset"] == "paper" and {"command", "seed", "package_version", "episodes"} <= set(entry)
    cfg, paper = load_policy(f"pretrained:{name}").config, preset("paper")
    assert (cfg.dynamics.decision_steps, cfg.agent.gamma, cfg.agent.algo) == (
        paper.dynamics.decision_steps, paper.agent.gamma, paper.agent.algo)
    assert entry["scenario"] == int(name[1:].split("-")[0])


@pytest.mark.parametrize("name", SHIPPED)
def test_no_collision_no_exit(results, name):
    safe = results[int(name[1:])]["criteria"]["safe"]
    assert safe["holds"], safe


@pytest.mark.parametrize("name", SHIPPED)
def test_expected_lane_changes_in_the_unperturbed_episode(results, name):
    scenario = int(name[1:])
    assert results[scenario]["per_episode"][0]["lanes_entered"] == EXPECTED_LANES[scenario]


@pytest.mark.parametrize("name", SHIPPED)
def test_no_lingering_and_never_alongside_v2(results, name):
    crit = results[int(name[1:])]["criteria"]
    assert crit["no_lingering"]["holds"], crit["no_lingering"]
    assert crit["v2"]["holds"], crit["v2"]


# The shipped policies whose comparison with MOBIL+IDM does not hold yet: none since session 24, when s4's
# gentler stage policy replaced the one that kept the time gap but drove harder than MOBIL+IDM
# (docs/research-log.md, "Shipping scenario 4's gentler policy"). Name one here to mark it as an expected failure.
BEHIND_MOBIL: set[str] = set()


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.xfail(
    strict=True, reason="drives harder than MOBIL+IDM (docs/agent.md)")) if n in BEHIND_MOBIL else n for n in SHIPPED])
def test_lower_comfort_and_inverse_ttc_than_mobil(results, name):
    comparison = results[int(name[1:])]["criteria"]["comparison"]
    assert comparison["holds"], comparison


def test_batched_evaluation_matches_episode_by_episode():
    """A policy runs on the batched core (record_batch) with the same result as through LaneChangeEnv."""
    name = SHIPPED[0]
    scenario = int(name[1:])
    controller = make_controller(f"pretrained:{name}", scenario, preset("default"))
    fast = evaluate(controller, scenario, 3, 7, controller.config, progress=False, batched=True)
    slow = evaluate(controller, scenario, 3, 7, controller.config, progress=False, batched=False)
    for a, b in zip(fast.per_episode, slow.per_episode):
        assert a["lane_changes"] == b["lane_changes"] and a["collision"] == b["collision"]
        assert a["comfort"] == pytest.approx(b["comfort"], rel=1e-3)
        assert a["max_inverse_ttc"] == pytest.approx(b["max_inverse_ttc"], rel=1e-3)
