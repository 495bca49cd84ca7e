"""``hybridlane reproduce``: the paper's results with one command.

Stages (each reuses what a previous run left under ``--out``):

1. train P-DQN (and MP-DQN with ``--algos``) on every scenario with the ``default`` and
   the ``paper`` preset, resuming interrupted runs and skipping finished ones
   (``runs/s{N}-{algo}-{preset}-seed{S}``);
2. evaluate every trained policy and MOBIL+IDM on the same unperturbed and perturbed
   episodes (``eval/``);
3. write Table 4 (``table4.csv``, ``table4.md``), Figures 5-9 (``figures/``), a GIF per
   scenario and controller (``animations/``) and ``report.md`` / ``report.html`` (with each
   agent's criteria of the agent issue, experiments/criteria.py).

``--pretrained`` skips training and uses the policies shipped with the package.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hybridlane.config import Config, ConfigError, preset
from hybridlane.experiments import UsageError

HELP = "reproduce Table 4 and Figures 5-9: train, evaluate against MOBIL+IDM, plot, report"

SCENARIOS = (1, 2, 3, 4)
PRESET_NAMES = ("default", "paper")
ALGOS = ("pdqn", "mpdqn")


@dataclass(frozen=True)
class Plan:
    """What one reproduction runs. ``train_episodes`` None uses each config's budget (the paper's)."""

    scenarios: tuple[int, ...] = SCENARIOS
    presets: tuple[str, ...] = PRESET_NAMES
    algos: tuple[str, ...] | None = None  # None: each preset's own agent.algo
    seeds: tuple[int, ...] = (0,)
    preset_seeds: dict[str, tuple[int, ...]] = field(default_factory=dict)  # preset -> seeds, overrides ``seeds``
    train_episodes: dict[str, dict[int, int]] | None = None  # preset -> scenario -> episodes
    eval_episodes: int = 100
    eval_seed: int = 1000
    quick: bool = False
    pretrained: bool = False
    overrides: tuple[str, ...] = field(default_factory=tuple)
    jobs: int = 1  # training runs at once, each in its own process on one core

    def seeds_for(self, preset_name: str) -> tuple[int, ...]:
        return self.preset_seeds.get(preset_name, self.seeds)

    def episodes_for(self, preset_name: str, scenario: int) -> int | None:
        if self.train_episodes is None:
            return None
        return self.train_episodes.get(preset_name, {}).get(scenario)


# Quick mode: budgets that finish every stage in minutes on a 2-core machine. The `default`
# preset learns scenario 1 in a few hundred episodes; the paper preset gets a token budget
# (it is shown to fail, not to succeed).
QUICK_TRAIN_EPISODES = {
    "default": {1: 400, 2: 400, 3: 400, 4: 400},
    "paper": {1: 60, 2: 60, 3: 60, 4: 60},
}
QUICK_EVAL_EPISODES = 20
QUICK_REFINE_EPISODES = 100  # per refine stage
QUICK_EXAM_EPISODES = 20  # train.exam_episodes, per run


def label(algo: str, preset_name: str) -> str:
    return f"{algo}-{preset_name}"


def _stage(message: str) -> None:
    print(f"[reproduce] {message}", file=sys.stderr, flush=True)


def reproduce(out: str | Path, plan: Plan, progress: bool = True) -> dict[str, Any]:
    """Run the plan into ``out``; returns {"rows", "figures", "animations", "report"}."""
    from hybridlane.experiments.animation import make_animations
    from hybridlane.experiments.criteria import attach_checks, check_criteria
    from hybridlane.experiments.evaluate import evaluate, make_controller, reference_config, write_evaluation
    from hybridlane.experiments.plots import make_figures
    from hybridlane.experiments.report import table4_rows, write_report, write_table4

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    wall: dict[str, float] = {}
    configs: dict[str, Config] = {}
    policies: dict[tuple[str, int, int], Any] = {}  # (label, scenario, seed) -> policy spec

    # 1. training
    start = time.perf_counter()
    if plan.pretrained:  # the shipped policies of both presets, for the scenarios that have one
        shipped = {p: shipped_policies(p) for p in ("default", "paper")}
        missing = [s for s in plan.scenarios if s not in shipped["default"]]
        if missing:
            _stage(f"no shipped policy for scenario {', '.join(map(str, missing))}: MOBIL+IDM only there")
        for preset_name, by_scenario in shipped.items():
            for scenario, (algo, seed) in by_scenario.items():
                if scenario in plan.scenarios:
                    policies[(label(algo, preset_name), scenario, seed)] = f"pretrained:{shipped_name(scenario, preset_name)}"
    else:
        from hybridlane.agents.checkpoint import CHECKPOINT_NAME
        from hybridlane.experiments.refine import final_run_dir, train_and_refine, training_done
        from hybridlane.experiments.train import curriculum_source, discard_unstarted

        jobs = [(s, a, p, seed) for s in plan.scenarios for p in plan.presets
                for a in _algos(plan, p) for seed in plan.seeds_for(p)]
        pending = []
        for i, (scenario, algo, preset_name, seed) in enumerate(jobs, 1):
            cfg = _quick_config(_config(preset_name, plan.overrides), plan)
            configs[label(algo, preset_name)] = cfg
            run_dir = _run_dir(out, scenario, algo, preset_name, seed)
            episodes = _budget(plan, preset_name, cfg, scenario)
            what = f"scenario {scenario}, {algo}, preset {preset_name}, seed {seed}"
            policies[(label(algo, preset_name), scenario, seed)] = str(final_run_dir(cfg, run_dir))
            source = curriculum_source(cfg, scenario)  # this seed's run of that scenario is the start, if trained
            source_run = _run_dir(out, source, algo, preset_name, seed) if source else None
            source_episodes = _budget(plan, preset_name, cfg, source) if source else None
            if training_done(cfg, scenario, run_dir, episodes):
                _stage(f"train {i}/{len(jobs)}: {what}: finished run reused")
                continue
            discard_unstarted(run_dir)  # a run stopped before its first checkpoint starts over
            if plan.jobs == 1:
                _stage(f"train {i}/{len(jobs)}: {what}" + (f", from scenario {source}'s policy" if source else ""))
                train_and_refine(cfg, scenario, algo, seed, run_dir, episodes=episodes,
                                 resume=(run_dir / CHECKPOINT_NAME).exists(), progress=progress,
                                 source_run=source_run, source_episodes=source_episodes)
            else:
                pending.append((what, (cfg, scenario, algo, seed, str(run_dir), episodes,
                                       (run_dir / CHECKPOINT_NAME).exists(), source_run, source_episodes)))
        if pending:
            _train_in_parallel(pending, plan.jobs, progress)
    wall["train"] = time.perf_counter() - start

    # 2. evaluation: every policy and MOBIL+IDM on the same episodes
    start = time.perf_counter()
    baseline_cfg = _config("default", plan.overrides)
    configs.setdefault("mobil-idm", baseline_cfg)
    results: dict[tuple[str, int], list[Any]] = {}
    filtered: dict[str, float] = {}  # controllers evaluated with the safety filter: label -> theta (1/s)
    criteria: list[dict[str, Any]] = []  # each agent's issue-4 criteria against MOBIL+IDM (evaluated first)
    jobs = [("mobil-idm", s, 0, "mobil-idm") for s in plan.scenarios] + [
        (lab, s, seed, spec) for (lab, s, seed), spec in policies.items()]
    for i, (lab, scenario, seed, spec) in enumerate(jobs, 1):
        _stage(f"evaluate {i}/{len(jobs)}: scenario {scenario}, {lab}" + (f", seed {seed}" if lab != "mobil-idm" else ""))
        own = reference_config(baseline_cfg) if lab == "mobil-idm" else baseline_cfg
        controller = make_controller(spec, scenario, own)
        cfg = getattr(controller, "config", own)
        configs.setdefault(lab, cfg)
        if cfg.dynamics.shield_inverse_ttc > 0:
            filtered.setdefault(lab, cfg.dynamics.shield_inverse_ttc)
        result = evaluate(controller, scenario, plan.eval_episodes, plan.eval_seed, cfg, progress=progress,
                          keep_tables=True)
        attach_checks(result, scenario)  # then keeps only the unperturbed episode's table
        write_evaluation(result, out / "eval" / f"s{scenario}-{lab}-seed{seed}", overwrite=True)
        results.setdefault((lab, scenario), []).append(result)
        if lab != "mobil-idm":
            criteria.append({"controller": lab, "seed": seed,
                             **check_criteria(result, results[("mobil-idm", scenario)][0], scenario)})
    wall["evaluate"] = time.perf_counter() - start

    # 3. table, figures, animations, report
    start = time.perf_counter()
    _stage("table 4, figures, animations, report")
    rows = table4_rows({key: [r.summary for r in value] for key, value in results.items()})
    write_table4(rows, out)
    curves = _training_curves(out, plan)
    figures = make_figures(out / "figures", results, curves=curves or None, cfg=baseline_cfg)
    firsts = {key: value[0] for key, value in results.items() if key[0] == "mobil-idm" or key[0].endswith("-default")}
    animations = make_animations(out / "animations", firsts, baseline_cfg)
    wall["figures"] = time.perf_counter() - start
    quick_note = None
    if plan.quick:
        budgets = ", ".join(f"{p}: {sorted(set(v.values()))[0]} episodes" for p, v in (plan.train_episodes or {}).items())
        quick_note = (f"Training budgets far below the paper's 2000 (3000 for scenario 4): {budgets}; "
                      f"{plan.eval_episodes} perturbed evaluation episodes per scenario instead of 100, so the "
                      "agents are barely trained. `hybridlane reproduce --pretrained` evaluates the shipped policies.")
    shipped_seeds: dict[str, dict[int, int]] = {}  # label -> {scenario: training seed}, with --pretrained
    for lbl, scenario, seed in policies if plan.pretrained else ():
        shipped_seeds.setdefault(f"shipped policies' training seeds, {lbl} (scenario: seed)", {})[scenario] = seed
    report = write_report(
        out, rows=rows, figures=figures, animations=animations, configs=configs,
        seeds={**(shipped_seeds if plan.pretrained else {f"training ({p})": list(plan.seeds_for(p)) for p in plan.presets}),
               "evaluation": [plan.eval_seed]},
        wall_times=wall,
        quick=plan.quick, quick_note=quick_note, paper_preset_confirmation=_paper_preset_text(rows), criteria=criteria,
        command=" ".join(["hybridlane", *sys.argv[1:]]) if sys.argv and sys.argv[0].endswith("hybridlane") else None,
        notes=[*_filter_note(filtered), *([] if plan.pretrained else [_episodes_note(out, plan), *_stages_note(out, plan)])],
    )
    (out / "reproduce.json").write_text(json.dumps({"wall_times": wall, "plan": _plan_dict(plan)}, indent=2))
    return {"rows": rows, "figures": figures, "animations": animations, "report": report}


def _filter_note(filtered: dict[str, float]) -> list[str]:
    """A note naming the controllers evaluated with the safety filter (label -> ``dynamics.shield_inverse_ttc``)."""
    from hybridlane.experiments.report import display_name

    if not filtered:
        return []
    named = ", ".join(f"{display_name(lab)} (theta = {theta:g} 1/s)" for lab, theta in filtered.items())
    return [f"**Safety filter.** {named} ran with the safety filter on (`dynamics.shield_inverse_ttc`, sim/shield.py; "
            "ours, not the paper's), which caps the ego's accelerations so that the inverse TTC to each car it "
            "closes on stays at most theta. Their inverse TTC is the filter's bound, not the policy's alone. "
            "MOBIL+IDM ran without it, as Sec. 4.2 has it (docs/research-log.md, session 15)."]


def _episodes_note(out: Path, plan: Plan) -> str:
    """The training episodes each run (and each refine stage of it) actually did, from its scalars.csv."""
    from hybridlane.experiments.refine import refine_stages
    from hybridlane.experiments.train import curriculum_source

    lines = [("Training episodes per run (from each run's scalars.csv; the paper's budget is 2000, 3000 for "
              "scenario 4):"), ""]
    for preset_name in plan.presets:
        seeds = plan.seeds_for(preset_name)
        for algo in _algos(plan, preset_name):
            lines.append(f"- {label(algo, preset_name)} (seeds {', '.join(map(str, seeds))}): "
                         f"{_episodes_cells(out, plan, algo, preset_name)}")
            source = curriculum_source(_config(preset_name, plan.overrides), 3)
            if source and 3 in plan.scenarios:
                lines.append(f"  - scenario 3 after starting from the scenario-{source} policy of its seed "
                             "(`curriculum.scenario_3_from`, docs/agent.md)")
            for name, _, _ in refine_stages(_quick_config(_config(preset_name, plan.overrides), plan)):
                lines.append(f"  - then refine stage `{name}` (docs/agent.md): "
                             f"{_episodes_cells(out, plan, algo, preset_name, name)}")
    return "\n".join(lines)


def _kept_name(kept: dict) -> str:
    """An exam winner in words: the stage's start, a check's episode or the checks' mean."""
    from hybridlane.experiments.checks import AVERAGE_EPISODE

    if kept["episode"] == AVERAGE_EPISODE:
        episodes = kept.get("average_of") or [0]
        return f"the mean of the checks from episode {episodes[0]}"
    if kept.get("members"):  # train.exam_ensemble
        return "the ensemble of " + ", ".join("the checks' mean" if e == AVERAGE_EPISODE else _kept_name({"episode": e})
                                              for e in kept["members"])
    return "the start" if kept["episode"] == 0 else f"episode {kept['episode']}"


def _stages_note(out: Path, plan: Plan) -> list[str]:
    """A table of what each run's refine stages kept, from their exam.json: the check's episode, its exam
    successes and its C and max ITTC against MOBIL+IDM's on the exam's starts (none without stages or exams)."""
    from hybridlane.experiments.report import display_name
    from hybridlane.experiments.checks import EXAM_NAME
    from hybridlane.experiments.refine import refine_stages, stage_tries

    rows = []
    for preset_name in plan.presets:
        cfg = _quick_config(_config(preset_name, plan.overrides), plan)
        stages = [name for name, _, _ in refine_stages(cfg)]
        for algo in _algos(plan, preset_name):
            for scenario in plan.scenarios:
                for seed in plan.seeds_for(preset_name):
                    run = _run_dir(out, scenario, algo, preset_name, seed)
                    tries = [(f"{name} (retry {k})" if k else name, where) for name in stages
                             for k, where in stage_tries(run, name, cfg.refine.stage_retries)]
                    for name, where in tries:
                        try:
                            exam = json.loads((where / EXAM_NAME).read_text())
                            kept = next(c for c in exam["candidates"] if c["episode"] == exam["policy_episode"])
                            base = exam["baseline"] or {}
                        except (OSError, ValueError, KeyError, StopIteration):
                            continue
                        rows.append(
                            f"| s{scenario} {display_name(label(algo, preset_name))} seed {seed} | {name} | "
                            + _kept_name(kept)
                            + f" | {kept['exam_successes']}/{exam['exam_episodes']} | "
                            f"{_fmt3(kept.get('exam_comfort'))} ({_fmt3(base.get('comfort'))}) | "
                            f"{_fmt3(kept.get('exam_max_inverse_ttc'))} ({_fmt3(base.get('max_inverse_ttc'))}) |")
    if not rows:
        return []
    return ["\n".join([
        "What each refine stage kept (its exam winner, `exam.json`): the check's episode (the start = the "
        "policy the stage began from), how many of the exam's perturbed starts pass criteria 1-5, and the mean "
        "comfort C and maximum inverse TTC on them, MOBIL+IDM's on the same starts in brackets:", "",
        "| run | stage | kept | exam successes | C (MOBIL+IDM) | max ITTC (MOBIL+IDM) |",
        "|---|---|---|---|---|---|", *rows])]


def _fmt3(value: Any) -> str:
    return "-" if value is None else f"{float(value):.3f}"


def _episodes_cells(out: Path, plan: Plan, algo: str, preset_name: str, stage: str | None = None) -> str:
    """``scenario 1: 2000, 2000; scenario 2: ...``: the episodes of each seed's run, or of its refine ``stage``."""
    from hybridlane.experiments.refine import stage_dir
    from hybridlane.experiments.train import episodes_done

    def where(scenario: int, seed: int) -> Path:
        run = _run_dir(out, scenario, algo, preset_name, seed)
        return run if stage is None else stage_dir(run, stage)

    return "; ".join(f"scenario {s}: " + ", ".join(str(episodes_done(where(s, seed))) for seed in plan.seeds_for(preset_name))
                     for s in plan.scenarios)


_STOPPING = None  # in a worker of _train_in_parallel: the event its parent sets when it stops


def _worker_init(stopping) -> None:
    global _STOPPING
    _STOPPING = stopping
    # A process started in the background by a script inherits SIGINT ignored: Ctrl-C and the SIGTERM
    # that _sigterm_as_ctrl_c passes on must reach the worker (train's loop saves a checkpoint on it).
    signal.signal(signal.SIGINT, signal.default_int_handler)


def _train_job(job: tuple) -> None:
    """One training run in a worker process (``--jobs``); XLA on one thread, no progress bar."""
    from hybridlane.experiments.refine import train_and_refine
    from hybridlane.experiments.train import prepare_jax

    prepare_jax()

    cfg, scenario, algo, seed, run_dir, episodes, resume, source_run, source_episodes = job
    if _STOPPING is not None and _STOPPING.is_set():  # queued before the stop: left for the rerun
        return
    train_and_refine(cfg, scenario, algo, seed, Path(run_dir), episodes=episodes, resume=resume, progress=False,
                     source_run=source_run, source_episodes=source_episodes)


def _train_in_parallel(pending: list[tuple[str, tuple]], jobs: int, progress: bool) -> None:
    """Train ``pending`` runs, ``jobs`` processes at a time. Each run is seeded on its own, so the
    results equal those of the one-at-a-time loop; an interrupted run resumes on the next call."""
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    from tqdm.auto import tqdm

    _stage(f"train {len(pending)} runs, {min(jobs, len(pending))} at a time")
    bar = tqdm(total=len(pending), desc="training runs", unit="run", disable=not progress)
    context = multiprocessing.get_context("spawn")
    stopping = context.Event()
    with _sigterm_as_ctrl_c(), ProcessPoolExecutor(max_workers=jobs, mp_context=context, initializer=_worker_init,
                                                   initargs=(stopping,)) as pool:
        running = {pool.submit(_train_job, job): what for what, job in pending}
        try:
            while running:
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for future in done:
                    what = running.pop(future)
                    future.result()  # a failed run stops the reproduction with its own error
                    _stage(f"trained: {what}")
                    bar.update(1)
        except BaseException:  # Ctrl-C, SIGTERM or a failed run: the runs not yet started wait for the rerun
            stopping.set()
            for future in running:
                future.cancel()
            raise
    bar.close()


@contextlib.contextmanager
def _sigterm_as_ctrl_c():
    """SIGTERM (``kill``, a batch system's stop) does what Ctrl-C does: each worker gets SIGINT, saves a
    checkpoint and stops, and this process stops with them. Ctrl-C reaches the whole process group, SIGTERM
    only this process: without it the workers trained on after it ended, into the runs a rerun resumes."""
    import multiprocessing

    def forward(signum, frame):
        for child in multiprocessing.active_children():
            os.kill(child.pid, signal.SIGINT)
        raise KeyboardInterrupt("stopped by SIGTERM: each run saved a checkpoint; the same command resumes")

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGTERM, forward)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def shipped_name(scenario: int, preset_name: str = "default") -> str:
    """The name of a shipped policy, ``pretrained:<name>``: ``sN`` for the ``default`` preset, ``sN-paper``."""
    return f"s{scenario}" if preset_name == "default" else f"s{scenario}-{preset_name}"


def shipped_policies(preset_name: str = "default") -> dict[int, tuple[str, int]]:
    """{scenario: (algorithm, training seed)} of the policies of a preset shipped in ``hybridlane/pretrained``
    (MANIFEST.json; an entry's ``preset`` is ``default`` where it names none)."""
    from importlib import resources

    manifest = resources.files("hybridlane").joinpath("pretrained", "MANIFEST.json")
    if not manifest.is_file():
        return {}
    entries = json.loads(manifest.read_text()).items()
    return {int(entry["scenario"]): (entry["algo"], int(entry["seed"])) for name, entry in entries
            if entry.get("preset", "default") == preset_name and name == shipped_name(int(entry["scenario"]), preset_name)}


def _algos(plan: Plan, preset_name: str) -> tuple[str, ...]:
    """The algorithms trained with a preset: ``--algos``, else the preset's own ``agent.algo``."""
    return plan.algos or (_config(preset_name, plan.overrides).agent.algo,)


def _config(preset_name: str, overrides: tuple[str, ...]) -> Config:
    from hybridlane.config import with_overrides

    return with_overrides(preset(preset_name), overrides) if overrides else preset(preset_name)


def _quick_config(cfg: Config, plan: Plan) -> Config:
    """Quick mode: refine stages of at most ``QUICK_REFINE_EPISODES`` episodes (the stages a config has)
    and an exam (``train.exam_episodes``) of at most ``QUICK_EXAM_EPISODES``."""
    if not plan.quick:
        return cfg
    import dataclasses

    r = cfg.refine
    return dataclasses.replace(
        cfg, refine=dataclasses.replace(
            r, comfort_episodes=min(r.comfort_episodes, QUICK_REFINE_EPISODES),
            inverse_ttc_episodes=min(r.inverse_ttc_episodes, QUICK_REFINE_EPISODES)),
        train=dataclasses.replace(cfg.train, exam_episodes=min(cfg.train.exam_episodes, QUICK_EXAM_EPISODES)))


def _budget(plan: Plan, preset_name: str, cfg: Config, scenario: int) -> int:
    """Training episodes of one run: the plan's (quick mode, --episodes), else the config's budget."""
    from hybridlane.experiments.train import episode_budget

    return plan.episodes_for(preset_name, scenario) or episode_budget(cfg, scenario)


def _run_dir(out: Path, scenario: int, algo: str, preset_name: str, seed: int) -> Path:
    """Where a reproduction keeps one training run."""
    return out / "runs" / f"s{scenario}-{algo}-{preset_name}-seed{seed}"


def _training_curves(out: Path, plan: Plan) -> dict[int, dict[str, list[Path]]]:
    """Fig. 5's input: {scenario: {label: [scalars.csv, one per seed]}} for every trained agent."""
    curves: dict[int, dict[str, list[Path]]] = {}
    for scenario in plan.scenarios:
        for preset_name in plan.presets:
            for algo in _algos(plan, preset_name):
                paths = [_run_dir(out, scenario, algo, preset_name, seed) / "scalars.csv"
                         for seed in plan.seeds_for(preset_name)]
                paths = [p for p in paths if p.exists()]
                if paths:
                    curves.setdefault(scenario, {})[label(algo, preset_name)] = paths
    return curves


def _paper_preset_text(rows: list[dict[str, Any]]) -> str | None:
    """Our runs' account of the paper preset, from its rows of Table 4."""
    paper = [r for r in rows if r["controller"].endswith("-paper")]
    if not paper:
        return None
    parts = []
    for r in paper:
        episodes = r.get("episodes")
        parts.append(
            f"scenario {r['scenario']}: {r.get('collisions')} collisions and {r.get('boundary_exits')} boundary "
            f"exits in {episodes} episodes, {_fmt(r.get('lane_changes'))} lane changes on average, "
            f"mean speed {_fmt(r.get('mean_speed'))} m/s")
    return "In our runs, the greedy policy trained with the `paper` preset shows " + "; ".join(parts) + "."


def _fmt(value: Any) -> str:
    return "n/a" if value is None else f"{value:.2f}"


def _plan_dict(plan: Plan) -> dict[str, Any]:
    return {k: (v if not isinstance(v, tuple) else list(v)) for k, v in plan.__dict__.items()}


# --------------------------------------------------------------------------- command line


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="results", help="output directory (finished runs in it are reused)")
    p.add_argument("--quick", action="store_true", help="small budgets: every artefact in minutes")
    p.add_argument("--pretrained", action="store_true", help="use the shipped policies instead of training")
    p.add_argument("--seeds", type=int, default=1, help="training seeds per scenario and preset (0..N-1)")
    p.add_argument("--paper-seeds", type=int, default=None,
                   help="training seeds for the paper preset, if not --seeds (it is shown to fail)")
    p.add_argument("--scenarios", type=int, nargs="+", default=list(SCENARIOS), help="scenarios to run")
    p.add_argument("--presets", nargs="+", default=list(PRESET_NAMES), help="presets to train (default paper)")
    p.add_argument("--algos", nargs="+", default=None,
                   help="algorithms to train, pdqn and/or mpdqn (default: each preset's agent.algo)")
    p.add_argument("--episodes", type=int, default=None, help="training episodes per run (default: the budget)")
    p.add_argument("--paper-episodes", type=int, default=None,
                   help="training episodes of the paper preset's runs, if not --episodes")
    p.add_argument("--eval-episodes", type=int, default=None, help="perturbed evaluation episodes (default 100)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="override a config value of every run (repeatable)")
    p.add_argument("--jobs", type=int, default=None,
                   help="training runs at once, one core each (default: the machine's cores)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def plan_from_args(args: argparse.Namespace) -> Plan:
    bad = [s for s in args.scenarios if s not in SCENARIOS]
    if bad:
        raise UsageError(f"unknown scenario {bad[0]}: choose from 1, 2, 3, 4")
    bad = [p for p in args.presets if p not in PRESET_NAMES]
    if bad:
        raise UsageError(f"unknown preset {bad[0]!r}: choose from default, paper")
    bad = [a for a in (args.algos or []) if a not in ALGOS]
    if bad:
        raise UsageError(f"unknown algorithm {bad[0]!r}: choose from pdqn, mpdqn")
    if args.seeds < 1:
        raise UsageError(f"--seeds must be at least 1, got {args.seeds}")
    if args.paper_seeds is not None and args.paper_seeds < 1:
        raise UsageError(f"--paper-seeds must be at least 1, got {args.paper_seeds}")
    if args.episodes is not None and args.episodes < 1:
        raise UsageError(f"--episodes must be at least 1, got {args.episodes}")
    if args.paper_episodes is not None and args.paper_episodes < 1:
        raise UsageError(f"--paper-episodes must be at least 1, got {args.paper_episodes}")
    if args.jobs is not None and args.jobs < 1:
        raise UsageError(f"--jobs must be at least 1, got {args.jobs}")
    if args.eval_episodes is not None and args.eval_episodes < 1:
        raise UsageError(f"--eval-episodes must be at least 1, got {args.eval_episodes}")
    overrides = tuple(args.overrides)
    try:
        _config("default", overrides)
    except ConfigError as err:
        raise UsageError(str(err)) from None
    train_episodes = QUICK_TRAIN_EPISODES if args.quick else None
    if args.episodes is not None:
        train_episodes = {p: {s: args.episodes for s in SCENARIOS} for p in PRESET_NAMES}
    if args.paper_episodes is not None:
        train_episodes = {**(train_episodes or {}), "paper": {s: args.paper_episodes for s in SCENARIOS}}
    eval_episodes = args.eval_episodes or (QUICK_EVAL_EPISODES if args.quick else 100)
    return Plan(scenarios=tuple(args.scenarios), presets=tuple(args.presets),
                algos=tuple(args.algos) if args.algos else None,
                seeds=tuple(range(args.seeds)),
                preset_seeds={} if args.paper_seeds is None else {"paper": tuple(range(args.paper_seeds))},
                train_episodes=train_episodes, eval_episodes=eval_episodes,
                quick=args.quick, pretrained=args.pretrained, overrides=overrides,
                jobs=args.jobs or max(1, len(os.sched_getaffinity(0))))


def run(args: argparse.Namespace) -> int:
    plan = plan_from_args(args)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out} exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as err:
        raise UsageError(f"cannot write to --out {out}: {err.strerror or err}") from None
    start = time.perf_counter()
    result = reproduce(out, plan, progress=not args.no_progress)
    print(f"report: {result['report'][0]}  ({time.perf_counter() - start:.0f} s)")
    return 0
