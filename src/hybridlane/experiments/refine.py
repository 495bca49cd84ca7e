"""The runs chained around one training (config sections ``refine`` and ``curriculum``).

``train_and_refine`` is what ``hybridlane train`` and ``reproduce`` run: a scenario with a
``curriculum_source`` first trains (or takes) that scenario's policy and starts from it; then ``train``;
then each refine stage (``refine_stages``), a training run of its own in ``stage_dir(run, name)`` that
starts from the policy the stage before kept, under the evaluation's metrics (docs/agent.md,
"Training loop"; docs/research-log.md, "Refining under the metrics" and after). ``final_run_dir`` is
where the run's final policy is.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from hybridlane.config import Config, to_toml
from hybridlane.experiments import UsageError
from hybridlane.experiments.checks import EXAM_NAME
from hybridlane.experiments.train import (
    check_demonstrator, curriculum_source, discard_unstarted, episode_budget, refuse_a_held_run, run_finished, train,
)


def refine_stages(cfg: Config) -> list[tuple[str, Config, int]]:
    """The refine stages of a run's config, in order: (name, the stage's config, episodes).

    A stage's config is the run's with constant ``refine.epsilon``, the larger of the two exam tolerances,
    ``refine.exam_episodes``, ``exam_candidates``, ``exam_average_from``, ``policy_average_rate``,
    ``baseline_share`` and ``smoothness_temporal`` when set, the stage's reward weights (and, in the inverse-TTC stage, margins,
    R3's and R4's scales, R4's slope, the section-end charge, the training starts' perturbation scale and
    the safety filter), ``refine.last_exam_tolerance`` in the last stage when set and ``refine.last_exam_ensemble`` there
    (only the last stage's policy may be an ensemble), ``refine.stage_set``'s
    settings last (``with_stage_set``), and no stages of its own;
    ``train.init_policy`` is set by ``train_and_refine``. With ``refine.inverse_ttc_stages`` > 1 the
    inverse-TTC stage is that many stages (``inverse-ttc-1``, ...), their thresholds ``hinge_thresholds``
    (``refine.inverse_ttc_last_repeats`` adds stages at the last threshold)."""
    import dataclasses

    from hybridlane.config import ConfigError, RefineConfig

    r = cfg.refine
    tolerance = max(cfg.train.exam_tolerance, r.exam_tolerance)
    base = dataclasses.replace(
        cfg, refine=RefineConfig(), train=dataclasses.replace(
            cfg.train, exam_tolerance=tolerance, exam_episodes=r.exam_episodes or cfg.train.exam_episodes,
            exam_candidates=r.exam_candidates or cfg.train.exam_candidates,
            exam_average_from=r.exam_average_from or cfg.train.exam_average_from,
            policy_average_rate=r.policy_average_rate or cfg.train.policy_average_rate,
            baseline_share=r.baseline_share or cfg.train.baseline_share),
        agent=dataclasses.replace(cfg.agent, epsilon_start=r.epsilon, epsilon_end=r.epsilon, epsilon_decay_episodes=0,
                                  smoothness_temporal=r.smoothness_temporal or cfg.agent.smoothness_temporal))
    comfort = dataclasses.replace(base, reward=dataclasses.replace(
        base.reward, weights=dataclasses.replace(base.reward.weights, comfort=r.comfort_weight)),
        train=dataclasses.replace(base.train, margin_measures=(
            base.train.margin_measures if r.comfort_stage_margin == "both" else r.comfort_stage_margin)))
    weights = comfort.reward.weights
    hinge = dataclasses.replace(comfort, train=dataclasses.replace(
        base.train, perturb_scale=base.train.perturb_scale * r.perturb_scale), dynamics=dataclasses.replace(
        comfort.dynamics, shield_inverse_ttc=r.shield_inverse_ttc or comfort.dynamics.shield_inverse_ttc),
        reward=dataclasses.replace(
        comfort.reward, inverse_ttc_delta_1_margin=r.inverse_ttc_delta_1_margin,
        inverse_ttc_delta_2_margin=r.inverse_ttc_delta_2_margin,
        lane_keeping_linear=r.lane_keeping_linear or comfort.reward.lane_keeping_linear,
        section_end_penalty=r.section_end_penalty or comfort.reward.section_end_penalty,
        weights=dataclasses.replace(weights, inverse_ttc=r.inverse_ttc_weight,
                                    lane_keeping=weights.lane_keeping * r.lane_keeping_scale,
                                    car_following=weights.car_following * r.car_following_scale)))
    stages = [("comfort", comfort, r.comfort_episodes)]
    thresholds = hinge_thresholds(r)  # each stage's reward.inverse_ttc_threshold
    for i, threshold in enumerate(thresholds, start=1):
        name = "inverse-ttc" if len(thresholds) == 1 else f"inverse-ttc-{i}"
        stages.append((name, dataclasses.replace(hinge, reward=dataclasses.replace(
            hinge.reward, inverse_ttc_threshold=threshold)), r.inverse_ttc_episodes))
    stages = [stage for stage in stages if stage[2] > 0]
    if stages:  # the last stage's winner is the run's policy
        name, last, n = stages[-1]
        tolerance = r.last_exam_tolerance if r.last_exam_tolerance >= 0 else last.train.exam_tolerance
        stages[-1] = (name, dataclasses.replace(last, train=dataclasses.replace(
            last.train, exam_tolerance=tolerance, exam_ensemble=r.last_exam_ensemble)), n)
    stages = with_stage_set(stages, r.stage_set)
    for name, stage_cfg, _ in stages[:-1]:
        if stage_cfg.train.exam_ensemble:
            raise ConfigError(f"refine.stage_set: train.exam_ensemble in stage {name}, whose policy is the next "
                              "stage's start (one network pair): only the last stage's policy may be an ensemble")
    for name, stage_cfg, _ in stages:
        if r.stage_retries and not stage_cfg.train.exam_episodes:
            raise ConfigError(f"refine.stage_retries: stage {name} holds no exam, which says whether it kept its "
                              "start (set refine.exam_episodes)")
    return stages


CHAIN_SET = ("train.init_policy", "train.exam_floor")  # _stage_chain sets them in each stage


def with_stage_set(stages: list[tuple[str, Config, int]], entries: tuple[str, ...]) -> list[tuple[str, Config, int]]:
    """``refine.stage_set``: each ``STAGE:section.field=value`` applied (``with_overrides``) to the config of
    the stage so named; an entry naming no stage of the chain, or a field the chain sets, is a ConfigError."""
    from hybridlane.config import ConfigError, with_overrides

    names = [name for name, _, _ in stages]
    assignments: dict[str, list[str]] = {name: [] for name in names}
    for entry in entries:
        name, sep, assignment = entry.partition(":")
        key = assignment.partition("=")[0].strip()
        if not sep or name.strip() not in assignments:
            raise ConfigError(f"refine.stage_set: {entry!r} names no stage of this chain (expected "
                              f"STAGE:section.field=value, STAGE one of: {', '.join(names) or 'none'})")
        if key.startswith(("refine.", "curriculum.")) or key in CHAIN_SET:
            raise ConfigError(f"refine.stage_set: {entry!r} sets {key}, which the chain sets itself")
        assignments[name.strip()].append(assignment)
    out = []
    for name, cfg, n in stages:
        if assignments[name]:
            try:
                cfg = with_overrides(cfg, assignments[name])
            except ConfigError as err:
                raise ConfigError(f"refine.stage_set, stage {name}: {err}") from None
        out.append((name, cfg, n))
    return out


def hinge_thresholds(refine) -> list[float]:
    """The hinge threshold of each inverse-TTC stage (1/s): ``refine.inverse_ttc_threshold_first`` stepping
    down geometrically to ``refine.inverse_ttc_threshold`` over ``refine.inverse_ttc_stages`` stages
    (0.2, 0.126, 0.08 for three; pretrained:s3's chain took 0.2, 0.12, 0.08), else that threshold in each;
    then ``refine.inverse_ttc_last_repeats`` more at ``refine.inverse_ttc_threshold``."""
    n, last, first = refine.inverse_ttc_stages, refine.inverse_ttc_threshold, refine.inverse_ttc_threshold_first
    steps = [first * (last / first) ** (i / (n - 1)) for i in range(n)] if first and n >= 2 else [last] * n
    return steps + [last] * refine.inverse_ttc_last_repeats


def stage_dir(run_dir: str | Path, name: str) -> Path:
    """Where a run keeps its refine stage ``name``."""
    return Path(run_dir) / f"refine-{name}"


def stage_tries(run_dir: str | Path, name: str, retries: int):
    """The directories of the tries of refine stage ``name`` (``refine.stage_retries``), in order, with their
    number (0 = the stage itself, then ``refine-<name>-retry-K``): a try follows only a try that kept its
    start (``kept_start``), read when the caller asks for the next one, so a caller may train each try first."""
    where = stage_dir(run_dir, name)
    yield 0, where
    for k in range(1, retries + 1):
        if not kept_start(where):
            return
        where = stage_dir(run_dir, f"{name}-retry-{k}")
        yield k, where


def kept_start(where: str | Path) -> bool:
    """Whether the stage (or try) in ``where`` kept the policy it began from: its exam's winner is its check
    at episode 0. A stage whose exam has not been held has kept nothing (False)."""
    path = Path(where) / EXAM_NAME
    if not path.is_file():
        return False
    try:
        return json.loads(path.read_text())["policy_episode"] == 0
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise UsageError(f"{path}: cannot read the stage's exam ({err!r})") from None


def curriculum_dir(run_dir: str | Path, source: int) -> Path:
    """Where a run trains the scenario ``source`` it starts from (``curriculum_source``)."""
    return Path(run_dir) / f"from-s{source}"


def curriculum_config(cfg: Config, start_policy: str | Path) -> Config:
    """The config of a run that starts from ``start_policy``: ``train.init_policy`` and the curriculum's epsilon."""
    import dataclasses

    c = cfg.curriculum
    return dataclasses.replace(
        cfg, train=dataclasses.replace(cfg.train, init_policy=str(start_policy)),
        agent=dataclasses.replace(cfg.agent, epsilon_start=c.epsilon_start, epsilon_decay_episodes=c.epsilon_decay_episodes))


def final_run_dir(cfg: Config, run_dir: str | Path) -> Path:
    """The directory of the run's final policy: its last refine stage's (that stage's last try, ``stage_tries``),
    else its own."""
    stages = refine_stages(cfg)
    if not stages:
        return Path(run_dir)
    *_, (_, last) = stage_tries(run_dir, stages[-1][0], cfg.refine.stage_retries)
    return last


def training_done(cfg: Config, scenario: int, run_dir: str | Path, episodes: int | None = None) -> bool:
    """Whether the run and every refine stage of it have trained all their episodes."""
    total = episode_budget(cfg, scenario) if episodes is None else int(episodes)
    if curriculum_source(cfg, scenario):  # train_and_refine trains such a run with the curriculum's config
        cfg = curriculum_config(cfg, cfg.train.init_policy)
    return run_finished(cfg, run_dir, total) and all(
        run_finished(stage_cfg, where, n) for where, stage_cfg, n in _stage_chain(cfg, Path(run_dir)))


def train_and_refine(config: Config, scenario: int, algo: str, seed: int, out_dir: str | Path,
                     episodes: int | None = None, resume: bool = False, progress: bool = True,
                     source_run: str | Path | None = None, source_episodes: int | None = None) -> Path:
    """``train``, then each refine stage (``refine_stages``) in ``stage_dir(out_dir, name)``, each from
    the policy the one before kept; returns the directory of the final policy (``final_run_dir``).

    A scenario with a ``curriculum_source`` starts from the policy of that scenario's training (not of
    its refine stages): ``source_run``'s when it is a finished run of this config and seed
    (``source_episodes`` long), else one trained first in ``curriculum_dir(out_dir, source)``; a
    ``train.init_policy`` in ``config`` is the start instead.
    ``episodes`` is the scenario's own training, not the source's.
    With ``resume`` a finished run or stage is kept as it is, an interrupted one resumes; a stage or
    source interrupted before its first checkpoint starts over (``discard_unstarted``), and so does the run
    itself when its own source (``curriculum_dir``) has started; with nothing to resume it is a UsageError."""
    import dataclasses

    from hybridlane.agents.checkpoint import CHECKPOINT_NAME
    from hybridlane.config import RefineConfig

    check_demonstrator(config, scenario)  # before a curriculum's source trains, not after
    for _, stage_cfg, _ in refine_stages(config):  # and each stage's (refine.stage_set may set one)
        check_demonstrator(stage_cfg, scenario)
    total = episode_budget(config, scenario) if episodes is None else int(episodes)
    run_dir = Path(out_dir)
    source = curriculum_source(config, scenario)
    # resumed before the run's own first checkpoint: it goes on only from a source of its own that started
    own_start = resume and not (run_dir / CHECKPOINT_NAME).exists()
    if own_start and not (source and (curriculum_dir(run_dir, source) / CHECKPOINT_NAME).exists()):
        raise UsageError(f"{run_dir}: nothing to resume (no {CHECKPOINT_NAME})")
    if source:
        if not resume:
            refuse_a_held_run(run_dir)  # before the source trains, not after
        start = config.train.init_policy  # a given start (or a resumed run's own) replaces the source's
        if not start:
            # The start is the source's training, not its refine stages: runs/s5/s3-from-s1r (docs/research-log.md)
            # started from a refined scenario-1 policy and merged behind V2.
            plain = dataclasses.replace(config, refine=RefineConfig(),  # a start: one network pair
                                        train=dataclasses.replace(config.train, exam_ensemble=0))
            if source_run is None or not training_done(plain, source, source_run, source_episodes):
                source_run = curriculum_dir(run_dir, source)
                if not training_done(plain, source, source_run, source_episodes):
                    discard_unstarted(source_run)
                    print(f"scenario {scenario} starts from a scenario-{source} policy (curriculum.scenario_3_from): "
                          f"training scenario {source} first in {source_run}", file=sys.stderr, flush=True)
                    train_and_refine(plain, source, algo, seed, source_run, episodes=source_episodes,
                                     resume=(source_run / CHECKPOINT_NAME).exists(), progress=progress)
            start = Path(source_run)
        config = curriculum_config(config, start)
    if own_start:  # interrupted in or after its source (curriculum_dir): the run itself starts over
        discard_unstarted(run_dir)
        train(config, scenario, algo, seed, run_dir, episodes=episodes, progress=progress)
    elif not (resume and run_finished(config, run_dir, total)):
        train(config, scenario, algo, seed, run_dir, episodes=episodes, resume=resume, progress=progress)
    else:  # reused (no learning difference): its config.toml names the stages now chained to it (final_policy)
        _record_config(run_dir, config)
    previous = run_dir
    for where, stage_cfg, n in _stage_chain(config, run_dir):
        if not run_finished(stage_cfg, where, n):
            discard_unstarted(where)  # a stage stopped before its first checkpoint starts over
            started = (where / CHECKPOINT_NAME).exists()
            train(stage_cfg, scenario, algo, seed, where, episodes=n, resume=started, progress=progress)
        previous = where
    return previous


def _record_config(run_dir: Path, config: Config) -> None:
    """Write ``config`` as ``run_dir``'s config.toml where it differs, as a resumed ``train`` does."""
    from hybridlane.agents.checkpoint import atomic_write_bytes

    text = to_toml(config)
    path = run_dir / "config.toml"
    try:
        if path.read_text() == text:
            return
    except OSError:
        pass
    atomic_write_bytes(path, text.encode())


def _stage_chain(config: Config, run_dir: Path):
    """(directory, config, episodes) of each refine stage of the run in ``run_dir``, and of each of its tries
    (``stage_tries``: the same start, ``train.draw_stream`` the try's number), its config starting from the
    last try of the stage before; with ``refine.exam_tolerance_over = chain`` the stages after the first
    get their exam floor from the first stage's exam, read once the caller has moved past that stage."""
    import dataclasses

    previous, floor = Path(run_dir), 0
    for k, (name, stage_cfg, n) in enumerate(refine_stages(config)):
        stage_cfg = dataclasses.replace(stage_cfg, train=dataclasses.replace(
            stage_cfg.train, init_policy=str(previous), exam_floor=floor))
        for attempt, where in stage_tries(run_dir, name, config.refine.stage_retries):
            # refine.stage_retries: a try from the same start, on draws of its own
            yield where, dataclasses.replace(stage_cfg, train=dataclasses.replace(
                stage_cfg.train, draw_stream=stage_cfg.train.draw_stream + attempt)), n
            previous = where
        if k == 0 and config.refine.exam_tolerance_over == "chain" and stage_cfg.train.exam_episodes:
            floor = chain_exam_floor(stage_dir(run_dir, name), stage_cfg.train.exam_tolerance)


def chain_exam_floor(first_stage: str | Path, tolerance: int) -> int:
    """``refine.exam_tolerance_over = chain``: the exam floor of a chain's later stages, the exam successes
    of the first stage's start (its check at episode 0, on the exam's starts, which are the same in every
    stage of a run) minus ``tolerance``."""
    path = Path(first_stage) / EXAM_NAME
    try:
        exam = json.loads(path.read_text())
        start = next(c for c in exam["candidates"] if c["episode"] == 0)
        return max(0, int(start["exam_score"][0]) - tolerance)
    except (OSError, ValueError, KeyError, TypeError, StopIteration) as err:
        raise UsageError(f"{path}: the first refine stage's exam has no row for its start ({err!r})") from None
