"""``hybridlane reproduce`` on a tiny budget writes every artefact (the real pipeline, not a mock)."""

import csv
import json

import pytest

from hybridlane.cli import main
from hybridlane.experiments.plots import FIGURE_FILES


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    code = main(["reproduce", "--out", str(out), "--scenarios", "1", "3", "--episodes", "2",
                 "--eval-episodes", "2", "--jobs", "2", "--no-progress"])
    assert code == 0
    return out


def test_writes_every_artefact(tiny_run):
    for name in ("table4.csv", "table4.md", "report.md", "report.html", "reproduce.json"):
        assert (tiny_run / name).stat().st_size > 0, name
    for stem in FIGURE_FILES.values():
        assert (tiny_run / "figures" / f"{stem}.png").exists(), stem
        assert (tiny_run / "figures" / f"{stem}.svg").exists(), stem
    gifs = sorted(p.name for p in (tiny_run / "animations").glob("*.gif"))
    assert len(gifs) == 4 and all(g.startswith(("s1-", "s3-")) for g in gifs)
    assert (tiny_run / "runs" / "s1-mpdqn-default-seed0" / "config.toml").exists() or any(
        (tiny_run / "runs").glob("s1-*-default-seed0"))


def test_report_has_the_agent_criteria(tiny_run):
    md = (tiny_run / "report.md").read_text()
    section = md[md.index("## Agent criteria (issue 4)"):]
    section = section[: section.index("\n## ")]
    rows = [line for line in section.splitlines() if line.startswith("| ") and "(seed 0)" in line]
    assert len(rows) == 4  # two scenarios, two presets; 3 episodes each (the unperturbed one and 2)
    assert all(line.split(" | ")[1] in ("1", "3") and "/3" in line for line in rows)


def test_report_gives_the_episodes_each_run_trained(tiny_run):
    text = (tiny_run / "report.md").read_text()
    assert "Training episodes per run" in text and "scenario 1: 2; scenario 3: 2" in text
    assert "scenario 3 after starting from the scenario-1 policy of its seed" in text


def test_table_has_a_row_per_scenario_and_controller(tiny_run):
    with open(tiny_run / "table4.csv") as fh:
        rows = list(csv.DictReader(fh))
    pairs = {(r["scenario"], r["controller"].split("-")[-1] if r["controller"] != "mobil-idm" else "mobil") for r in rows}
    assert pairs == {(s, c) for s in ("1", "3") for c in ("mobil", "default", "paper")}
    assert all(r["comfort_paper"] for r in rows if r["controller"] == "mobil-idm")


def _returns(run_dir):
    with open(run_dir / "scalars.csv") as fh:
        return [(r["episode"], r["return"], r["critic_loss"]) for r in csv.DictReader(fh)]


def test_parallel_training_equals_one_run_at_a_time(tiny_run, tmp_path):
    # the module's run trained its four runs two at a time, each in its own process
    out = tmp_path / "serial"
    assert main(["reproduce", "--out", str(out), "--scenarios", "3", "--presets", "default", "--episodes", "2",
                 "--eval-episodes", "1", "--jobs", "1", "--no-progress"]) == 0
    (serial,) = (out / "runs").glob("s3-*-default-seed0")
    assert _returns(serial) == _returns(tiny_run / "runs" / serial.name)


def test_scenario_3_starts_from_the_scenario_1_run_of_its_seed(tiny_run, tmp_path):
    """`default` trains scenario 3 from the scenario-1 policy of the same seed (curriculum.scenario_3_from):
    one at a time it takes the reproduction's own scenario-1 run; run beside it (--jobs 2) it trains the
    same scenario-1 run in its from-s1/ first."""
    from hybridlane.config import load_config

    runs = tiny_run / "runs"
    assert _returns(runs / "s3-mpdqn-default-seed0" / "from-s1") == _returns(runs / "s1-mpdqn-default-seed0")
    assert not (runs / "s3-mpdqn-paper-seed0" / "from-s1").exists()  # the paper preset trains from scratch
    out = tmp_path / "serial13"
    assert main(["reproduce", "--out", str(out), "--scenarios", "1", "3", "--presets", "default", "--episodes", "2",
                 "--eval-episodes", "1", "--jobs", "1", "--no-progress"]) == 0
    s1, s3 = out / "runs" / "s1-mpdqn-default-seed0", out / "runs" / "s3-mpdqn-default-seed0"
    assert not (s3 / "from-s1").exists() and load_config(s3 / "config.toml").train.init_policy == str(s1)
    assert _returns(s3) == _returns(runs / "s3-mpdqn-default-seed0")


def test_rerun_reuses_finished_runs(tiny_run, capsys):
    scalars = sorted((tiny_run / "runs").glob("*/scalars.csv"))
    before = [p.stat().st_mtime_ns for p in scalars]
    assert main(["reproduce", "--out", str(tiny_run), "--scenarios", "1", "3", "--episodes", "2",
                 "--eval-episodes", "2", "--no-progress"]) == 0
    assert [p.stat().st_mtime_ns for p in scalars] == before


def test_rerun_with_another_config_refuses_the_finished_runs(tiny_run, capsys):
    """A finished run is reused only with the config it was trained with: another reward weight into the same
    --out is a one-line error naming the field, and nothing is retrained or overwritten."""
    scalars = sorted((tiny_run / "runs").glob("*/scalars.csv"))
    before = [p.stat().st_mtime_ns for p in scalars]
    report = (tiny_run / "report.md").read_text()
    assert main(["reproduce", "--out", str(tiny_run), "--scenarios", "1", "--episodes", "2", "--eval-episodes", "2",
                 "--no-progress", "--set", "reward.weights.comfort=1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "trained with another config at reward.weights.comfort (0.3, not 1.0)" in err
    assert [p.stat().st_mtime_ns for p in scalars] == before and (tiny_run / "report.md").read_text() == report


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--scenarios", "7"], "unknown scenario 7"),
        (["--seeds", "0"], "--seeds must be at least 1"),
        (["--jobs", "0"], "--jobs must be at least 1"),
        (["--paper-seeds", "0"], "--paper-seeds must be at least 1"),
        (["--paper-episodes", "0"], "--paper-episodes must be at least 1"),
        (["--presets", "fast"], "unknown preset 'fast'"),
        (["--set", "reward.delta_9=1"], "unknown config key 'reward.delta_9'"),
    ],
)
def test_bad_input_is_one_line_and_nothing_written(tmp_path, capsys, argv, message):
    out = tmp_path / "out"
    assert main(["reproduce", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    assert not out.exists()


def test_pretrained_evaluates_the_shipped_policies(tmp_path):
    from hybridlane.experiments.reproduce import shipped_policies

    shipped = shipped_policies()
    assert shipped, "nothing shipped"
    out = tmp_path / "pre"
    assert main(["reproduce", "--pretrained", "--out", str(out), "--scenarios", "1", "3",
                 "--eval-episodes", "2", "--no-progress"]) == 0
    with open(out / "table4.csv") as fh:
        rows = list(csv.DictReader(fh))
    controllers = {(r["scenario"], r["controller"]) for r in rows}
    assert ("1", f"{shipped[1][0]}-default") in controllers and ("1", "mobil-idm") in controllers
    assert ("3", "mobil-idm") in controllers and not (out / "runs").exists()  # nothing trained
    report = (out / "report.md").read_text()  # the criteria table names each policy's training seed
    for scenario in (1, 3):
        assert f"| {shipped[scenario][0]}-default (seed {shipped[scenario][1]}) | {scenario} |" in report
    seeds = {1: shipped[1][1], 3: shipped[3][1]}
    assert f"- shipped policies' training seeds, {shipped[1][0]}-default (scenario: seed): {seeds}" in report
    paper = shipped_policies("paper")  # the paper preset's, where shipped, beside them (Table 4's paper row)
    for scenario in set(paper) & {1, 3}:
        assert (str(scenario), f"{paper[scenario][0]}-paper") in controllers
    assert "- training (" not in report  # nothing was trained


def test_paper_seeds_sets_the_paper_preset_apart():
    import argparse

    from hybridlane.experiments.reproduce import add_arguments, plan_from_args

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    plan = plan_from_args(parser.parse_args(["--seeds", "3", "--paper-seeds", "1"]))
    assert plan.seeds_for("default") == (0, 1, 2) and plan.seeds_for("paper") == (0,)
    assert plan_from_args(parser.parse_args(["--seeds", "2"])).seeds_for("paper") == (0, 1)
    plan = plan_from_args(parser.parse_args(["--paper-episodes", "500"]))
    assert plan.episodes_for("paper", 4) == 500 and plan.episodes_for("default", 4) is None  # None: the budget


def test_refine_stages_are_trained_reused_and_evaluated(tmp_path, capsys, monkeypatch):
    """With refine stages the reproduction trains them after each run, evaluates the last stage's
    policy, reports the stages' episodes, and reuses the finished chain on a rerun; quick mode caps them."""
    from hybridlane.experiments.reproduce import QUICK_EXAM_EPISODES, QUICK_REFINE_EPISODES, Plan, _quick_config
    from hybridlane.config import preset, with_overrides

    from hybridlane.experiments import evaluate as evaluate_module

    specs = []
    real = evaluate_module.make_controller
    monkeypatch.setattr(evaluate_module, "make_controller", lambda spec, *a: specs.append(spec) or real(spec, *a))
    out = tmp_path / "refined"
    argv = ["reproduce", "--out", str(out), "--scenarios", "1", "--presets", "default", "--episodes", "2",
            "--eval-episodes", "1", "--jobs", "1", "--no-progress",
            "--set", "refine.comfort_episodes=2", "--set", "refine.inverse_ttc_episodes=3",
            "--set", "refine.shield_inverse_ttc=0.09"]
    assert main(argv) == 0
    run = out / "runs" / "s1-mpdqn-default-seed0"
    assert len(_returns(run / "refine-comfort")) == 2 and len(_returns(run / "refine-inverse-ttc")) == 3
    report = (out / "report.md").read_text()
    assert "then refine stage `comfort`" in report and "then refine stage `inverse-ttc`" in report
    assert specs == ["mobil-idm", str(run / "refine-inverse-ttc")]  # the last stage's policy is evaluated
    # the report has a row per stage with what its exam kept
    exam = json.loads((run / "refine-inverse-ttc" / "exam.json").read_text())
    kept = next(c for c in exam["candidates"] if c["episode"] == exam["policy_episode"])
    row = next(line for line in report.splitlines() if line.startswith("| s1 MP-DQN") and "| inverse-ttc |" in line)
    assert f"| {kept['exam_successes']}/{exam['exam_episodes']} |" in row
    assert f"{kept['exam_comfort']:.3f} ({exam['baseline']['comfort']:.3f})" in row
    assert sum(line.startswith("| s1 MP-DQN") for line in report.splitlines()) == 2  # comfort, inverse-ttc
    # the last stage learnt and is evaluated with the safety filter, MOBIL+IDM without it, and the report says so
    note = next(line for line in report.splitlines() if line.startswith("**Safety filter.**"))
    assert "MP-DQN" in note and "(theta = 0.09 1/s)" in note and "MOBIL+IDM ran without it" in note
    assert "MOBIL+IDM (theta" not in note
    capsys.readouterr()
    before = (run / "refine-inverse-ttc" / "scalars.csv").stat().st_mtime_ns
    assert main(argv) == 0
    assert "finished run reused" in capsys.readouterr().err
    assert (run / "refine-inverse-ttc" / "scalars.csv").stat().st_mtime_ns == before
    cfg = with_overrides(preset("default"), ["refine.comfort_episodes=1000", "refine.inverse_ttc_episodes=0"])
    quick = _quick_config(cfg, Plan(quick=True))
    assert (quick.refine.comfort_episodes, quick.refine.inverse_ttc_episodes) == (QUICK_REFINE_EPISODES, 0)
    assert cfg.train.exam_episodes > QUICK_EXAM_EPISODES == quick.train.exam_episodes
    assert _quick_config(cfg, Plan()) == cfg


def test_sigterm_stops_the_training_workers_as_ctrl_c_does():
    """SIGTERM reaches reproduce's process alone (Ctrl-C the whole group): it is passed on to the pool's
    workers as SIGINT (train saves a checkpoint and stops on it) and stops reproduce itself; the workers
    take SIGINT even when started with it ignored (a script's background job)."""
    import multiprocessing
    import os
    import signal
    import time
    from concurrent.futures import ProcessPoolExecutor

    from hybridlane.experiments.reproduce import _sigterm_as_ctrl_c, _worker_init

    context = multiprocessing.get_context("spawn")
    before = signal.signal(signal.SIGINT, signal.SIG_IGN)  # inherited by the workers, as from `script &`
    try:
        with ProcessPoolExecutor(1, mp_context=context, initializer=_worker_init, initargs=(context.Event(),)) as pool:
            assert pool.submit(int, "1").result(timeout=60) == 1  # the worker is up
            sleeping = pool.submit(time.sleep, 60)
            time.sleep(1)
            with pytest.raises(KeyboardInterrupt, match="SIGTERM"), _sigterm_as_ctrl_c():
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(5)  # the handler raises before this ends
            assert isinstance(sleeping.exception(timeout=30), KeyboardInterrupt)  # the SIGINT ended the sleep
    finally:
        signal.signal(signal.SIGINT, before)
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL  # the handler is gone after the block


def test_the_stages_note_names_what_each_exam_kept():
    from hybridlane.experiments.reproduce import _kept_name

    assert _kept_name({"episode": 0}) == "the start"
    assert _kept_name({"episode": 256}) == "episode 256"
    assert _kept_name({"episode": -1, "average_of": [252, 276]}) == "the mean of the checks from episode 252"
    assert (_kept_name({"episode": -1003, "members": [976, 0, -1]})
            == "the ensemble of episode 976, the start, the checks' mean")


def test_the_stages_note_lists_a_stages_retries(tmp_path):
    """refine.stage_retries: the stages note has a row for each try of a stage, after the try that kept its start."""
    import json

    from hybridlane.experiments.refine import refine_stages, stage_dir
    from hybridlane.experiments.reproduce import Plan, _config, _run_dir, _stages_note

    plan = Plan(scenarios=(1,), presets=("default",), overrides=("refine.comfort_episodes=4", "refine.stage_retries=1"))
    cfg = _config("default", plan.overrides)
    first = refine_stages(cfg)[0][0]
    run = _run_dir(tmp_path, 1, cfg.agent.algo, "default", 0)

    def exam(where, kept):
        where.mkdir(parents=True)
        rows = [{"episode": e, "exam_successes": n, "exam_comfort": c, "exam_max_inverse_ttc": i}
                for e, n, c, i in [(0, 398, 0.4, 0.2), (8, 399, 0.3, 0.09)]]
        (where / "exam.json").write_text(json.dumps({
            "exam_episodes": 400, "policy_episode": kept, "candidates": rows,
            "baseline": {"comfort": 0.33, "max_inverse_ttc": 0.1}}))

    exam(stage_dir(run, first), 0)
    exam(stage_dir(run, f"{first}-retry-1"), 8)
    rows = [line for line in _stages_note(tmp_path, plan)[0].splitlines() if line.startswith("| s1")]
    assert len(rows) == 2
    assert f"| {first} | the start | 398/400 | 0.400 (0.330) | 0.200 (0.100) |" in rows[0]
    assert f"| {first} (retry 1) | episode 8 | 399/400 | 0.300 (0.330) | 0.090 (0.100) |" in rows[1]
