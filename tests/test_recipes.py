"""The config files under recipes/: they load, they say what docs/agent.md's recipe says, and their
stages are the ones the docs describe."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from hybridlane.config import load_config, preset, to_flat_dict, with_overrides
from hybridlane.experiments.refine import refine_stages

ROOT = Path(__file__).resolve().parents[1]
RECIPES = ROOT / "recipes"


def docs_recipe_sets() -> list[str]:
    """The ``--set`` values of docs/agent.md's recipe command (the block after "The latest recipe")."""
    text = (ROOT / "docs" / "agent.md").read_text()
    block = re.search(r"The latest recipe.*?```\n(.*?)```", text, re.S)
    assert block, "docs/agent.md has no recipe block"
    words = shlex.split(block.group(1).replace("\\\n", " "))
    return [words[i + 1] for i, w in enumerate(words) if w == "--set"]


def test_stages_toml_is_the_recipe_of_the_docs():
    from_docs = with_overrides(preset("default"), docs_recipe_sets())
    assert to_flat_dict(load_config(RECIPES / "stages.toml")) == to_flat_dict(from_docs)


def test_the_scenario_1_recipe_adds_the_section_end_and_the_mean():
    stages, best = (to_flat_dict(load_config(RECIPES / name)) for name in ("stages.toml", "s1-best.toml"))
    assert {k: best[k] for k in stages if stages[k] != best[k]} == {
        "observation.section_end": True, "reward.section_end_penalty": -150.0,
        "refine.section_end_penalty": -300.0, "refine.exam_average_from": 0.25}


@pytest.mark.parametrize("name", ["stages.toml", "s1-best.toml"])
def test_the_recipes_stages(name):
    cfg = load_config(RECIPES / name)
    stages = refine_stages(cfg)
    assert [s[0] for s in stages] == ["comfort", "inverse-ttc-1", "inverse-ttc-2", "inverse-ttc-3"]
    assert [s[2] for s in stages] == [1000] * 4
    thresholds = [s[1].reward.inverse_ttc_threshold for s in stages[1:]]
    assert thresholds == pytest.approx([0.2, 0.2 * 0.4 ** 0.5, 0.08])  # 0.2 down to 0.08 in geometric steps
    assert [s[1].train.exam_tolerance for s in stages] == [4, 4, 4, 0]
    assert all(s[1].train.exam_episodes == 400 for s in stages)
    comfort, *hinges = (s[1] for s in stages)
    assert comfort.train.perturb_scale == 1.0 and all(h.train.perturb_scale == 2.0 for h in hinges)
    assert all(h.reward.weights.lane_keeping == pytest.approx(cfg.reward.weights.lane_keeping / 3) for h in hinges)
    if name == "s1-best.toml":
        assert comfort.reward.section_end_penalty == -150.0
        assert all(h.reward.section_end_penalty == -300.0 for h in hinges)
        assert all(s[1].train.exam_average_from == 0.25 for s in stages)
    else:
        assert all(s[1].reward.section_end_penalty == 0.0 and s[1].train.exam_average_from == 0.0 for s in stages)


def test_the_scenario_2_chain():
    """recipes/s2-chain.toml: s1-best's training with the hinge from the first episode, then two hinge stages
    at 0.08 1/s that differ only by refine.stage_set: the first demonstrates, the second charges the time gap
    and its exam scores ensembles of its best candidates too (refine.last_exam_ensemble)."""
    cfg = load_config(RECIPES / "s2-chain.toml")
    best_cfg = load_config(RECIPES / "s1-best.toml")
    chain, best = to_flat_dict(cfg), to_flat_dict(best_cfg)
    assert {k: v for k, v in chain.items() if not k.startswith("refine.") and v != best[k]} == {
        "reward.weights.inverse_ttc": 100.0, "reward.inverse_ttc_threshold": 0.2,
        "reward.inverse_ttc_delta_1_margin": 0.3, "reward.inverse_ttc_delta_2_margin": 3.0,
        "train.exam_order": "below_first"}
    stages = refine_stages(cfg)
    assert [(name, n) for name, _, n in stages] == [("inverse-ttc-1", 1000), ("inverse-ttc-2", 1000)]
    first, second = (to_flat_dict(s[1]) for s in stages)
    last_of_best = to_flat_dict(refine_stages(best_cfg)[-1][1])  # s1-best's last hinge stage, at 0.08 1/s
    assert {k: v for k, v in first.items() if v != last_of_best[k]} == {
        "train.baseline_share": 0.5, "train.baseline_controller": "scripted-pass", "train.baseline_filter": "criteria",
        "train.baseline_share_decay": 0.6, "agent.demonstration_weight": 2.0, "train.exam_tolerance": 400,
        "train.exam_order": "below_first"}
    assert {k: v for k, v in second.items() if v != last_of_best[k]} == {
        "reward.weights.time_gap": 10.0, "reward.time_gap_window": 17.0, "reward.time_gap_tolerance": 0.15,
        "train.exam_tolerance": 4, "train.exam_order": "below_first", "train.exam_ensemble": 5}


def test_the_scenario_3_chain():
    """recipes/s3-chain.toml: recipes/stages.toml with scenario 3's R3 x 4, 1,500-episode hinge stages and a
    fourth at 0.08 1/s, MOBIL+IDM's demonstrations in every hinge stage, the -10,000 terminal penalty, R3 at
    twice the preset's weight and the hinge at 800 in the stages at 0.08, the last exam scoring ensembles, and
    one more try of a stage that keeps its start (docs/research-log.md, sessions 32-35)."""
    cfg = load_config(RECIPES / "s3-chain.toml")
    chain, stages_toml = to_flat_dict(cfg), to_flat_dict(load_config(RECIPES / "stages.toml"))
    changed = {k for k in chain if chain[k] != stages_toml[k]}
    assert changed == {"refine.inverse_ttc_episodes", "refine.inverse_ttc_last_repeats", "refine.car_following_scale",
                       "refine.last_exam_ensemble", "refine.stage_set", "refine.stage_retries"}
    assert cfg.refine.stage_retries == 1  # a stage that keeps its start tries once more (session 35)
    stages = refine_stages(cfg)
    assert [(name, n) for name, _, n in stages] == [
        ("comfort", 1000), ("inverse-ttc-1", 1500), ("inverse-ttc-2", 1500), ("inverse-ttc-3", 1500),
        ("inverse-ttc-4", 1500)]
    comfort, *hinges = (s[1] for s in stages)
    assert [h.reward.inverse_ttc_threshold for h in hinges] == pytest.approx([0.2, 0.2 * 0.4 ** 0.5, 0.08, 0.08])
    assert [s[1].train.exam_tolerance for s in stages] == [4, 4, 4, 4, 0]
    assert [s[1].train.exam_ensemble for s in stages] == [0, 0, 0, 0, 5]
    assert comfort.train.baseline_share == 0.0 and comfort.agent.demonstration_weight == 0.0
    assert [h.train.baseline_share for h in hinges] == [0.5, 0.25, 0.25, 0.25]
    assert all(h.train.baseline_controller == "mobil-idm" and h.train.baseline_filter == "criteria"
               and h.train.baseline_share_decay == 0.6 and h.agent.demonstration_weight == 2.0 for h in hinges)
    default_penalty = cfg.reward.terminal_penalty
    assert [s[1].reward.terminal_penalty for s in stages] == [default_penalty] * 3 + [-10000.0] * 2
    r3 = cfg.reward.weights.car_following
    assert [h.reward.weights.car_following for h in hinges] == pytest.approx([4 * r3, 4 * r3, 2 * r3, 2 * r3])
    assert [h.reward.weights.inverse_ttc for h in hinges] == pytest.approx([400.0, 400.0, 800.0, 800.0])
