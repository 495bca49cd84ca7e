"""The diagnostic scripts under tools/ (ittc_peaks.py, reward_terms.py) on real episodes."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from hybridlane.baselines import MobilIdmController
from hybridlane.config import preset
from hybridlane.envs.lane_change import LaneChangeEnv
from hybridlane.experiments import metrics
from hybridlane.experiments.evaluate import evaluation_config
from hybridlane.experiments.record import record_episode

TOOLS = Path(__file__).resolve().parents[1] / "tools"


def _tool(name):
    spec = importlib.util.spec_from_file_location(name, TOOLS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_ittc_peak_is_the_metrics_maximum_and_names_its_case():
    """MOBIL+IDM's scenario-1 peak is V1's longitudinal case (docs/agent.md): the value is Table 4's."""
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
    assert len(terms) == 8 and abs(terms.sum() - ret) <= 8  # each cell is rounded to a unit
    assert terms[3] < -1000  # R4 charges the time in lane 1 while lane 2 is ideal
