"""The evaluation: seeds, statistics, atomic output, and the command line."""

import json
import math

import numpy as np
import pytest

from hybridlane import cli
from hybridlane.baselines import MobilIdmController
from hybridlane.config import preset, with_overrides
from hybridlane.experiments import UsageError
from hybridlane.experiments import evaluate as ev
from hybridlane.experiments.metrics import METRIC_NAMES
from hybridlane.experiments.record import EpisodeTable

CFG = preset("default")


class FakePolicy:
    """A trained-policy stand-in (contract 2): keep lane, accelerate; it ends by hitting V1."""

    decision_steps = 5
    scenario = 1

    def __init__(self):
        self.config = preset("default")
        self.resets = 0

    def reset(self):
        self.resets += 1

    def act(self, obs, info):
        assert obs.shape == (24,)
        return 1, np.array([0.0, 1.0])


@pytest.fixture(scope="module")
def result():
    return ev.evaluate(MobilIdmController(CFG), 1, 3, 7, CFG, progress=False)


def test_result_layout(result):
    assert len(result.per_episode) == 4 and len(result.tables) == 1
    assert [row["perturbed"] for row in result.per_episode] == [False, True, True, True]
    assert result.per_episode[0]["seed"] == 7
    assert result.config.dynamics.decision_steps == 1  # the baseline's decision step, whatever the preset says
    s = result.summary
    assert s["controller"] == "mobil-idm" and s["scenario"] == 1 and s["episodes"] == 3
    assert set(s["metrics"]) == set(METRIC_NAMES)
    for stats in s["metrics"].values():
        assert set(stats) == {"mean", "std", "min", "max", "ci95_low", "ci95_high", "n"}
    assert s["counts"] == {"collisions": 0, "boundary_exits": 0, "end_of_section": 3}
    assert s["unperturbed"]["comfort"] == result.per_episode[0]["comfort"]
    comfort = [row["comfort"] for row in result.per_episode[1:]]
    assert s["metrics"]["comfort"]["mean"] == pytest.approx(np.mean(comfort))
    assert s["metrics"]["comfort"]["max"] == max(comfort)


def test_episodes_are_reproducible_and_independent_of_their_number(result):
    again = ev.evaluate(MobilIdmController(CFG), 1, 2, 7, CFG, progress=False)
    for a, b in zip(again.per_episode, result.per_episode[:3]):
        assert a == b
    other = ev.evaluate(MobilIdmController(CFG), 1, 2, 8, CFG, progress=False)
    assert other.per_episode[1]["seed"] != result.per_episode[1]["seed"]
    assert len(set(ev.episode_seeds(0, 50))) == 51


def test_batched_and_one_env_paths_agree():
    a = ev.evaluate(MobilIdmController(CFG), 4, 2, 3, CFG, progress=False, batched=True)
    b = ev.evaluate(MobilIdmController(CFG), 4, 2, 3, CFG, progress=False, batched=False)
    for ra, rb in zip(a.per_episode, b.per_episode):
        for name in METRIC_NAMES:
            assert ra[name] == pytest.approx(rb[name], abs=1e-9, nan_ok=True), name


def test_describe_by_hand():
    d = ev.describe([1.0, 2.0, 3.0, 4.0, float("nan")])
    std = math.sqrt(5.0 / 3.0)
    assert d["n"] == 4 and d["mean"] == 2.5 and d["min"] == 1.0 and d["max"] == 4.0
    assert d["std"] == pytest.approx(std)
    half = 3.182446305284263 * std / 2.0  # t_{0.975, 3}
    assert (d["ci95_low"], d["ci95_high"]) == pytest.approx((2.5 - half, 2.5 + half))
    single = ev.describe([3.0])
    assert single["mean"] == 3.0 and math.isnan(single["std"]) and math.isnan(single["ci95_low"])
    assert ev.describe([])["n"] == 0


@pytest.mark.parametrize("df, value", [(1, 12.706204736174694), (4, 2.7764451051977934), (99, 1.9842169515864174),
                                       (10**5, 1.9599877075346095)])
def test_student_t_quantile(df, value):
    assert ev.student_t_quantile(0.95, df) == pytest.approx(value, rel=1e-9)


def test_bad_arguments_of_evaluate():
    with pytest.raises(UsageError, match="scenario"):
        ev.evaluate(MobilIdmController(CFG), 7, 1, 0, CFG, progress=False)
    with pytest.raises(UsageError, match="episodes"):
        ev.evaluate(MobilIdmController(CFG), 1, 0, 0, CFG, progress=False)


def test_write_evaluation(result, tmp_path):
    out = ev.write_evaluation(result, tmp_path / "deep" / "eval")
    assert sorted(p.name for p in out.iterdir()) == ["config.toml", "episodes.csv", "summary.json", "trajectory.csv"]
    summary = json.loads((out / "summary.json").read_text())  # strict JSON: NaN written as null
    assert summary["metrics"]["comfort"]["mean"] == pytest.approx(result.summary["metrics"]["comfort"]["mean"])
    lines = (out / "episodes.csv").read_text().splitlines()
    assert len(lines) == 1 + 4 and lines[0].startswith("episode,seed,perturbed,")
    back = EpisodeTable.from_csv(out / "trajectory.csv")
    assert np.array_equal(back["x"], result.tables[0]["x"])
    assert [p.name for p in (tmp_path / "deep").iterdir()] == ["eval"]  # no temporary directory left
    with pytest.raises(UsageError, match="not empty"):
        ev.write_evaluation(result, out)
    ev.write_evaluation(result, out, overwrite=True)
    assert [p.name for p in (tmp_path / "deep").iterdir()] == ["eval"]


def test_an_error_while_writing_leaves_nothing(result, tmp_path, monkeypatch):
    def broken(self, path):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(EpisodeTable, "to_csv", broken)
    with pytest.raises(UsageError, match="No space left"):
        ev.write_evaluation(result, tmp_path / "eval")
    assert list(tmp_path.iterdir()) == []


def run_cli(capsys, *argv):
    code = cli.main(["evaluate", *argv])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.mark.parametrize("argv, message", [
    (["--controller", "mobil-idm", "--scenario", "7"], "scenario"),
    (["--controller", "mobil-idm", "--scenario", "1", "--episodes", "0"], "--episodes"),
    (["--controller", "mobil-idm", "--scenario", "1", "--episodes", "ten"], "--episodes"),
    (["--controller", "idm-only", "--scenario", "1"], "unknown controller"),
    (["--controller", "scripted-pass", "--scenario", "3"], "scenarios 1, 2, 4, not 3"),
    (["--scenario", "1"], "exactly one of"),
    (["--controller", "mobil-idm", "--policy", "x", "--scenario", "1"], "exactly one of"),
    (["--controller", "mobil-idm", "--scenario", "1", "--set", "road.lane_width=-1"], "lane_width"),
])
def test_cli_bad_input_is_one_line(capsys, tmp_path, argv, message):
    out = tmp_path / "eval"
    code, _, err = run_cli(capsys, *argv, "--out", str(out), "--no-progress")
    assert code == 2
    assert message in err and err.count("\n") == 1
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_cli_unwritable_out(capsys, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    code, _, err = run_cli(capsys, "--controller", "mobil-idm", "--scenario", "1", "--episodes", "1",
                           "--out", str(blocker / "eval"), "--no-progress")
    assert code == 2 and "cannot write" in err and err.count("\n") == 1


def test_cli_runs_the_baseline(capsys, tmp_path):
    out = tmp_path / "eval-s3"
    code, stdout, _ = run_cli(capsys, "--controller", "mobil-idm", "--scenario", "3", "--episodes", "2",
                              "--seed", "1", "--out", str(out), "--no-progress")
    assert code == 0 and "mobil-idm scenario 3" in stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["unperturbed"]["lane_changes"] == 2.0 and summary["episodes"] == 2


def test_cli_runs_the_scripted_pass(capsys, tmp_path):
    out = tmp_path / "eval-s2"
    code, stdout, _ = run_cli(capsys, "--controller", "scripted-pass", "--scenario", "2", "--episodes", "2",
                              "--out", str(out), "--no-progress")
    assert code == 0 and "scripted-pass scenario 2" in stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["unperturbed"]["lane_changes"] == 1.0 and summary["counts"]["collisions"] == 0


def test_cli_policy_without_agents_or_with_a_bad_spec(capsys, tmp_path):
    code, _, err = run_cli(capsys, "--policy", str(tmp_path / "no-such-run"), "--scenario", "1", "--episodes", "1",
                           "--out", str(tmp_path / "eval"), "--no-progress")
    assert code == 2 and err.count("\n") == 1
    assert not (tmp_path / "eval").exists()


def test_cli_policy_goes_through_the_same_output(capsys, tmp_path, monkeypatch):
    fake = FakePolicy()
    monkeypatch.setattr(ev, "_load_policy", lambda spec: fake)
    out = tmp_path / "eval"
    code, stdout, _ = run_cli(capsys, "--policy", "runs/fake", "--episodes", "2", "--out", str(out), "--no-progress")
    assert code == 0 and fake.resets == 3
    summary = json.loads((out / "summary.json").read_text())
    assert summary["scenario"] == 1 and summary["decision_steps"] == 5 and summary["controller"] == "policy:runs/fake"
    assert summary["counts"]["collisions"] == 2  # accelerating into V1
    table = EpisodeTable.from_csv(out / "trajectory.csv")
    assert np.isfinite(table.pivot("reward_total")[5, 0]) and np.isnan(table.pivot("reward_total")[4, 0])


def test_decision_step_follows_the_controller():
    cfg = with_overrides(CFG, ["dynamics.decision_steps=3"])
    assert ev.evaluation_config(MobilIdmController(cfg), cfg).dynamics.decision_steps == 1
    assert ev.evaluation_config(FakePolicy(), cfg).dynamics.decision_steps == 5


def test_trained_config_is_the_policys_own_else_the_fallback():
    fallback = with_overrides(preset("default"), ["reward.tau=1.5"])
    assert ev.trained_config(MobilIdmController(preset("paper")), fallback) is fallback  # MOBIL+IDM was not trained
    policy = ev.make_controller("pretrained:s1", 1, fallback)
    assert ev.trained_config(policy, fallback) is policy.config and policy.config.reward.tau == 2.0


def test_the_reference_runs_without_the_safety_filter():
    shielded = with_overrides(CFG, ["dynamics.shield_inverse_ttc=0.05", "reward.tau=1.5"])
    ref = ev.reference_config(shielded)
    assert ref.dynamics.shield_inverse_ttc == 0 and ref.reward.tau == 1.5  # only the filter goes
    assert ev.reference_config(CFG) is CFG
    # The filter changes what MOBIL+IDM does when it is asked for (hybridlane evaluate --controller ... --set)
    plain = ev.evaluate(MobilIdmController(CFG), 1, 2, 0, CFG, progress=False)
    filtered = ev.evaluate(MobilIdmController(shielded), 1, 2, 0, shielded, progress=False)
    assert filtered.summary["metrics"]["max_inverse_ttc"]["mean"] < plain.summary["metrics"]["max_inverse_ttc"]["mean"]
