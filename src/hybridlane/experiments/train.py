"""``hybridlane train``: train P-DQN or MP-DQN on one scenario (Algorithm 1), with checkpoints and resume.

    hybridlane train --scenario 1 --algo mpdqn --seed 0 --out runs/s1-mpdqn [--episodes N]
                     [--preset default|paper] [--config FILE] [--set a.b=v ...] [--resume]

Episodes run ``train.num_envs`` at a time in lockstep on the batched environment
(one compiled act call per decision step for all of them); an environment whose
episode ended waits for the round to finish. After each decision step the agent makes
``agent.updates_per_transition`` updates per stored transition, ``train.updates_per_call``
of them per compiled call. Every random draw is a pure function of the seed and a counter
(episode index for the environment, decision-step counter for exploration, update-call
counter for the minibatches), so a resumed run repeats an uninterrupted one exactly.

The run directory holds ``config.toml`` (the exact config), ``run.json``, ``scalars.csv``
(one row per episode), ``checkpoint.msgpack`` (networks, optimisers, replay buffer,
counters; written every ``train.checkpoint_every`` episodes, at the end and on Ctrl-C),
``policy.msgpack`` (what ``load_policy`` reads) and TensorBoard events in ``tb/`` when
tensorboardX is installed.

A greedy unperturbed episode every ``train.eval_every`` episodes gives ``greedy_success``:
no collision or boundary exit, the expected lane changes (``EXPECTED_LANES``), and the
episode ends in the ideal lane within ``train.success_offset`` of its centre
(``train.check_success = "lanes"``), or all of issue 4's criteria 1-5 hold on it
(``"criteria"``, ``criteria_check``). ``train.check_episodes`` adds perturbed starts to
each check, and ``train.keep_best`` keeps the policy of the check with the most successes.
With ``train.exam_episodes``, the ``train.exam_candidates`` best checks' policies (kept in
``candidates/``) are re-scored after the last episode on that many perturbed starts of their
own, and the best of them becomes ``policy.msgpack`` (``exam.json`` has every score);
``train.exam_tolerance`` lets the smaller criterion-6 margin decide between candidates that pass
nearly as many (``exam_winner``); ``train.exam_average_from`` adds the mean of the later checks' networks
to the exam's candidates (stochastic weight averaging), ``train.exam_ensemble`` the action ensembles of
its best candidates. With ``train.policy_average_rate`` the checks, the exam and
``policy.msgpack`` judge an exponential moving average of the online networks (Polyak-Ruppert
averaging) while training acts with the online ones. With ``train.comfort_target`` (and ``inverse_ttc_target``,
``time_gap_target``) each check also adapts those terms' weights as Lagrange multipliers (``dual_update``),
and every minibatch is priced at the current ones (``dual_rewards``). The checks and the exam are in ``experiments/checks.py``; the refine
stages and the curriculum, the runs chained around this one, in ``experiments/refine.py``.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from hybridlane.baselines import MobilIdmController, ScriptedPassController, unsupported_scenario
from hybridlane.config import Config, ConfigError, load_config, to_flat_dict, to_toml, with_overrides
from hybridlane.config.agent import CONSTRAINED_TERMS
from hybridlane.experiments import UsageError
from hybridlane.experiments.checks import (
    AVERAGE_EPISODE, CANDIDATES_DIR, EXAM_NAME, EXPECTED_LANES, average_candidate_path, candidate_path, check_baseline,
    check_means, check_score, check_seed, criteria_check, ensemble_episode, ensemble_members, env_seed, exam_seed,
    exam_winner, rank_candidates, run_checks,
)
from hybridlane.experiments.criteria import LINGER_LIMIT_S
from hybridlane.experiments.record import vehicle_state
from hybridlane.sim.actions import parameter_bounds, project_action
from hybridlane.sim.observation import OBSERVATION_NAMES, OBSERVATION_SIZE, normalisation_scale, observation_size

HELP = "train a P-DQN or MP-DQN agent on one scenario (checkpoints, --resume)"

# Config fields that may differ between a run and its resumption (they do not change the learning).
# Fields a resumed run may change: budgets and intervals, and where the networks start (used at the start
# only). _check_resume also ignores the refine and curriculum sections: they shape the runs around this one,
# and a change of train.exam_episodes between two sizes above 0 (the same candidates, another exam);
# train.exam_tolerance, train.exam_order and train.exam_ensemble only change the exam's choice (the last among
# more candidates), which a resumed run makes again.
RESUMABLE_FIELDS = {"train.episodes", "train.episodes_scenario_4", "train.checkpoint_every", "train.eval_every",
                    "train.init_policy", "train.exam_tolerance", "train.exam_floor", "train.exam_order",
                    "train.exam_ensemble"}
# One intra-op XLA thread: the networks are small and the machine's cores are shared.
ONE_XLA_THREAD = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
# train.baseline_controller: who drives train.baseline_share's episodes
DEMONSTRATORS = {"mobil-idm": MobilIdmController, "scripted-pass": ScriptedPassController}


# ---------------------------------------------------------------------------
# Training
# ---------------------------------------------------------------------------
def draw_seed(seed: int, fixed: int = -1, stream: int = 0) -> int:
    """The seed of a run's own draws: ``train.draw_seed`` (``fixed``) when set, else the run's seed; with
    ``train.draw_stream`` k > 0 a seed derived from that one and k (numpy's SeedSequence), below 2**31."""
    base = seed if fixed < 0 else fixed
    if stream == 0:
        return base
    return int(np.random.SeedSequence([base, stream]).generate_state(1)[0] >> 1)


def episode_budget(cfg: Config, scenario: int) -> int:
    """The paper's training episodes for a scenario (Sec. 4.2.1: 2,000; 3,000 for scenario 4); a scenario
    trained from another one's policy (``curriculum_source``) has ``curriculum.episodes`` after it."""
    if curriculum_source(cfg, scenario):
        return cfg.curriculum.episodes
    return cfg.train.episodes_scenario_4 if scenario == 4 else cfg.train.episodes


def curriculum_source(cfg: Config, scenario: int) -> int:
    """The scenario whose trained policy ``scenario`` starts from (``curriculum.scenario_3_from``); 0 = none."""
    return cfg.curriculum.scenario_3_from if scenario == 3 else 0


def training_env_config(cfg: Config) -> Config:
    """The config of the training episodes' environment: ``train.perturb_scale`` widens (or narrows) the
    perturbation of their starts; the checks, the exam and the evaluation use ``cfg`` as it is."""
    import dataclasses

    k = cfg.train.perturb_scale
    if k == 1.0:
        return cfg
    t = cfg.traffic
    return dataclasses.replace(cfg, traffic=dataclasses.replace(
        t, perturb_position=t.perturb_position * k, perturb_speed=t.perturb_speed * k))


def epsilon_at(cfg: Config, episode: int) -> float:
    """Linear decay from agent.epsilon_start to agent.epsilon_end over agent.epsilon_decay_episodes."""
    a = cfg.agent
    if a.epsilon_decay_episodes <= 0:
        return a.epsilon_end
    frac = min(1.0, episode / a.epsilon_decay_episodes)
    return a.epsilon_start + frac * (a.epsilon_end - a.epsilon_start)


# Criteria 6 and 5 as constraints (train.comfort_target, ...; config.agent.CONSTRAINED_TERMS): the checks
# measure each (dual_measure) and adapt its term's weight (dual_update), a Lagrangian relaxation as in RCPO.
DUAL_STEP_RATIO = 2.0  # a check's measure over its target counts at most this far from 1 (either way)


def ends_centred(last_obs: np.ndarray, cfg: Config) -> np.ndarray:
    """Per row of episodes' last observations: in the ideal lane (dn_0 = 0) within train.success_offset of its
    centre (dp_c, Eq. 8), as criterion 2 ends; the observation's scale undone when it is normalised."""
    dp_c, dn_0 = OBSERVATION_NAMES.index("dp_c"), OBSERVATION_NAMES.index("dn_0")
    scale = normalisation_scale(cfg) if cfg.observation.normalize else np.ones(OBSERVATION_SIZE)
    in_ideal_lane = np.abs(last_obs[:, dn_0] * scale[dn_0]) < 0.5  # dn_0 counts whole lanes: 0 or +-1
    return in_ideal_lane & (last_obs[:, dp_c] * scale[dp_c] <= cfg.train.success_offset)


def draw_failed_starts(pool: list[int], fresh: list[int], n_active: int, share: float,
                       rng: np.random.Generator) -> tuple[list[int], np.ndarray, list[int]]:
    """train.failed_start_share: the round's starts (env seeds), whether each is a replay, and the pool after.
    The last round(share x n_active) active slots (at most the pool's size) take starts drawn from ``pool``
    without replacement; the drawn leave the pool (``add_failed_starts`` puts them back if they fail again)."""
    starts, replayed = list(fresh), np.zeros(len(fresh), bool)
    n = min(len(pool), int(round(share * n_active)))
    if not n:
        return starts, replayed, list(pool)
    picks = sorted(rng.choice(len(pool), n, replace=False).tolist())
    for slot, j in zip(range(n_active - n, n_active), picks):
        starts[slot], replayed[slot] = pool[j], True
    return starts, replayed, [x for j, x in enumerate(pool) if j not in picks]


def check_demonstrator(cfg: Config, scenario: int) -> None:
    """A UsageError before any training when train.baseline_controller cannot drive ``scenario``'s episodes
    (the scripted pass makes one change to lane 2)."""
    if (cfg.train.baseline_controller == "scripted-pass" and max(cfg.train.baseline_share, cfg.refine.baseline_share) > 0
            and (why := unsupported_scenario(scenario)) is not None):
        raise UsageError(f"train.baseline_controller: {why}")


def baseline_share_at(tc, episode: int, total_episodes: int) -> float:
    """train.baseline_share at a round's first episode: constant, or with train.baseline_share_decay falling
    linearly to 0 at that fraction of the run's episodes."""
    if tc.baseline_share_decay == 0:
        return tc.baseline_share
    return tc.baseline_share * max(0.0, 1.0 - episode / (tc.baseline_share_decay * total_episodes))


def baseline_slots(n_active: int, num_envs: int, share: float) -> np.ndarray:
    """train.baseline_share: which of a round's slots the demonstrator drives, the first round(share x n_active)
    (the replayed failed starts take the last active slots)."""
    return np.arange(num_envs) < int(round(share * n_active))


def baseline_actions(k: np.ndarray, x: np.ndarray, k_base: np.ndarray, a_base: np.ndarray, slots: np.ndarray,
                     low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The round's actions (k [E], every k's parameters x [E, 3, 2]) with the baseline's in ``slots``: its k,
    and its (a_x, a_y) clipped into that k's range of Table 1 as x[k]; the other k's parameters stay the
    actor's, which P-DQN's critic reads beside them."""
    k, x = np.where(slots, k_base, k), np.array(x, copy=True)
    rows = np.flatnonzero(slots)
    x[rows, k[rows]], _ = project_action(np.asarray(k[rows]), np.asarray(a_base, float)[rows], low, high)
    return k, x


def add_failed_starts(pool: list[int], starts: list[int], failed: np.ndarray, size: int) -> list[int]:
    """The pool with the failed ``starts`` added, each once and latest last, cut to the latest ``size``."""
    for start in (s for s, f in zip(starts, failed) if f):
        pool = [x for x in pool if x != start] + [start]
    return pool[-size:]


def dual_terms(cfg: Config) -> list[tuple[str, float, float, float]]:
    """The adapted weights of ``cfg``: (term, target, floor = its configured weight, ceiling)."""
    tc = cfg.train
    return [(term, getattr(tc, target), getattr(cfg.reward.weights, term), getattr(tc, ceiling))
            for term, target, ceiling in CONSTRAINED_TERMS if getattr(tc, target) > 0]


def dual_measure(term: str, checks: list[dict[str, Any]], baseline: dict[str, float]) -> tuple[float, float] | None:
    """A check's (measure, reference) for ``term``'s target: mean C or mean maximum inverse TTC and
    MOBIL+IDM's on the same starts; for the time gap the share of episodes that miss criterion 5 (and 1).
    None where the scenario has no such criterion (the time gap outside scenarios 2 and 4)."""
    if term == "time_gap":
        judged = [c["criteria"]["time_gap"] for c in checks if c["criteria"]["time_gap"] is not None]
        return (sum(not ok for ok in judged) / len(judged), 1.0) if judged else None
    name = "comfort" if term == "comfort" else "max_inverse_ttc"
    return check_means(checks, baseline)[name], baseline[name]


def dual_update(weight: float, measured: float, reference: float, target: float, rate: float, floor: float,
                ceiling: float) -> float:
    """One check's step of a multiplier (a Lagrangian's dual variable, multiplicative ascent).

    ``measured`` over ``target x reference`` above 1 raises the weight, below 1 lowers it:
    ``weight x ratio ** rate``, the ratio held within 1 / DUAL_STEP_RATIO and DUAL_STEP_RATIO (so a
    measure of 0 or far off its target moves the weight by a bounded factor), the weight within
    [floor, ceiling].
    """
    ratio = min(max(measured / (target * reference), 1.0 / DUAL_STEP_RATIO), DUAL_STEP_RATIO) if reference > 0 else 1.0
    return float(min(max(weight * ratio ** rate, floor), ceiling))


def dual_rewards(batch: dict[str, np.ndarray], extra: np.ndarray) -> dict[str, np.ndarray]:
    """A replay batch's rewards under the current multipliers: stored reward + costs . extra.

    The stored reward has the config's weights; ``extra`` [terms] is (current - configured weight) x
    ``reward.training_scale`` per adapted term and ``costs`` [..., terms] their unweighted sums, so the
    whole replay is priced at the multipliers of now, not at those of when it was stored.
    """
    out = dict(batch)
    costs = out.pop("costs")
    out["reward"] = out["reward"] + costs @ extra.astype(np.float32)
    return out


def _as_list(raw: Any) -> list:
    """A list as a checkpoint stored it (msgpack may give a list as {"0": .., "1": ..})."""
    return [raw[key] for key in sorted(raw, key=int)] if isinstance(raw, dict) else list(raw or [])


def _score_from_doc(raw: Any) -> tuple:
    """A check score as a checkpoint stored it."""
    raw = _as_list(raw)
    return (int(raw[0]), *(int(v) if isinstance(v, int) else float(v) for v in raw[1:]))


class _Stop:
    """Ctrl-C asks the loop to stop at the end of the round (after a checkpoint); twice stops now."""

    def __init__(self):
        self.requested = False
        self._old = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
        return False


def train(config: Config, scenario: int, algo: str, seed: int, out_dir: str | Path, episodes: int | None = None,
          resume: bool = False, progress: bool = True) -> Path:
    """Train ``algo`` (``pdqn`` or ``mpdqn``) on ``scenario`` and return the run directory (contract 6).

    ``episodes`` defaults to the config's budget for the scenario. With ``resume`` the run continues
    from ``out_dir``'s checkpoint (the config must match the stored one, except the train fields
    in ``RESUMABLE_FIELDS``); without it ``out_dir`` must not hold a run.
    """
    import dataclasses

    import jax
    import optax

    from hybridlane import __version__
    from hybridlane.agents.checkpoint import (
        BEST_POLICY_NAME, CHECKPOINT_FORMAT, CHECKPOINT_NAME, POLICY_NAME, POLICY_FORMAT, atomic_write_bytes, read_msgpack,
        restore_tree, write_msgpack,
    )
    from hybridlane.agents.policy import Policy, build_agent, ensemble_payload, policy_payload
    from hybridlane.agents.replay import ReplayBuffer
    from hybridlane.envs import LaneChangeVectorEnv
    from hybridlane.sim.rewards import TERM_NAMES

    if scenario not in EXPECTED_LANES:
        raise UsageError(f"scenario must be 1, 2, 3 or 4, got {scenario!r}")
    if algo not in ("pdqn", "mpdqn"):
        raise UsageError(f"algo must be pdqn or mpdqn, got {algo!r}")
    if not isinstance(seed, int) or seed < 0:
        raise UsageError(f"seed must be a non-negative integer, got {seed!r}")
    cfg = dataclasses.replace(config, agent=dataclasses.replace(config.agent, algo=algo))
    check_demonstrator(cfg, scenario)
    total_episodes = episode_budget(cfg, scenario) if episodes is None else int(episodes)
    if total_episodes < 1:
        raise UsageError(f"episodes must be at least 1, got {total_episodes}")
    run_dir = Path(out_dir)
    ckpt_path, policy_path, scalars_path = run_dir / CHECKPOINT_NAME, run_dir / POLICY_NAME, run_dir / "scalars.csv"
    best_path = run_dir / BEST_POLICY_NAME
    best: dict[str, Any] | None = None  # train.keep_best: the best check's score and policy payload
    candidates: list[dict[str, Any]] = []  # train.exam_episodes: the best checks' scores, episodes, payloads

    agent = build_agent(cfg)
    tc = cfg.train
    # train.draw_seed, draw_stream: the training's own draws; the checks' and the exam's starts stay the run's seed's
    draw = draw_seed(seed, tc.draw_seed, tc.draw_stream)
    state = agent.init(jax.random.key(draw))
    start_digest = None  # train.init_policy: which policy the run started from (run.json; run_finished checks it)
    if tc.init_policy and not resume:
        state, start_digest = _initial_networks(state, cfg, tc.init_policy)
    anchor = _anchor(cfg, state)
    # train.policy_average_rate: the averaged networks the checks judge, (actor, critic); None = the online ones
    # (copies: update_many donates the state's buffers)
    average = jax.tree.map(jax.numpy.copy, (state.actor, state.critic)) if tc.policy_average_rate > 0 else None
    # train.exam_average_from: the sum (float64) of the judged networks of every check from average_first on
    average_first = (max(1, math.ceil(tc.exam_average_from * total_episodes))
                     if tc.exam_average_from > 0 and tc.exam_episodes else None)
    check_sum: dict[str, Any] = {"episodes": [], "actor": None, "critic": None}
    failed_starts: list[int] = []  # train.failed_start_share: the env seeds of failed training starts, latest last
    duals = dual_terms(cfg)  # train.comfort_target, inverse_ttc_target, time_gap_target: weights the checks adapt
    demonstrations = cfg.agent.demonstration_weight > 0  # agent.demonstration_weight: the replay marks them
    buffer = ReplayBuffer(cfg.agent.replay_size, observation_size(cfg), cost_dim=len(duals),
                          demonstrations=demonstrations)
    counters = {"episode": 0, "vstep": 0, "update_calls": 0, "pending": 0.0, "transitions": 0,
                **{f"{term}_weight": floor for term, _, floor, _ in duals}}
    if resume:
        if not ckpt_path.is_file():
            raise UsageError(f"{run_dir}: nothing to resume (no {CHECKPOINT_NAME})")
        doc = read_msgpack(ckpt_path, CHECKPOINT_FORMAT)
        _check_resume(doc, cfg, scenario, algo, seed, ckpt_path)
        start_digest = doc.get("run", {}).get("init_policy_digest")
        _check_start(cfg, start_digest, run_dir)
        state = jax.tree.map(jax.numpy.asarray, restore_tree(state, doc["train_state"], "the training state", ckpt_path))
        if average is not None:
            if not doc.get("average"):
                raise UsageError(f"{ckpt_path}: no averaged networks stored (train.policy_average_rate)")
            average = tuple(jax.tree.map(jax.numpy.asarray, restore_tree(
                template, doc["average"][name], f"the averaged {name}", ckpt_path))
                for template, name in ((state.actor, "actor"), (state.critic, "critic")))
        try:
            buffer.load_state_dict(doc["replay"])
        except (ValueError, KeyError) as err:
            raise UsageError(f"{ckpt_path}: replay buffer does not match this configuration ({err})") from None
        counters = {key: type(value)(doc["counters"][key]) for key, value in counters.items()}
        rows = _read_rows(scalars_path, counters["episode"])
        if tc.keep_best and doc.get("best") and best_path.is_file():
            stored = doc["best"]
            score = _score_from_doc(stored.get("score", [stored["successes"], stored["mean_return"]]))
            best = {"score": score, "payload": read_msgpack(best_path, POLICY_FORMAT)}
        failed_starts = [int(x) for x in _as_list(doc.get("failed_starts"))]
        if average_first is not None and doc.get("check_average"):
            stored = doc["check_average"]
            check_sum = {"episodes": [int(x) for x in _as_list(stored["episodes"])],
                         "actor": stored["actor"], "critic": stored["critic"]}
        for entry in _as_list(doc.get("candidates")):
            episode = int(entry["episode"])
            candidates.append({"score": _score_from_doc(entry["score"]), "episode": episode,
                               "payload": read_msgpack(candidate_path(run_dir, episode), POLICY_FORMAT)})
    else:
        refuse_a_held_run(run_dir)
        rows = []
    run_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(run_dir / "config.toml", to_toml(cfg).encode())
    run_info = {"scenario": scenario, "algo": algo, "seed": seed, "episodes": total_episodes,
                "package_version": __version__}
    if start_digest:
        run_info["init_policy_digest"] = start_digest
    atomic_write_bytes(run_dir / "run.json", (json.dumps(run_info, indent=2) + "\n").encode())
    writer = _ScalarWriter(scalars_path, rows, run_dir)

    check_starts = ([0] + [check_seed(seed, j) for j in range(1, tc.check_episodes)],
                    [False] + [True] * (tc.check_episodes - 1))
    exam_starts = ([exam_seed(seed, j) for j in range(1, tc.exam_episodes + 1)], [True] * tc.exam_episodes)
    baseline = check_baseline(scenario, cfg, *check_starts) if tc.check_success == "criteria" else None
    measures = tc.margin_measures
    # A fine-tune keeps its start unless a check beats it: the start's check (episode 0) stays in the exam's
    # candidates even when later checks outrank it on the check's starts (docs/research-log.md, session 9).
    start_episode = 0 if tc.keep_best and tc.init_policy else None
    e = tc.num_envs
    replay_failed = tc.failed_start_share > 0  # train.failed_start_share: judge each training start
    track_ends = replay_failed and tc.failed_start_test == "episode"  # that test reads each episode's end
    demonstrator = DEMONSTRATORS[tc.baseline_controller](training_env_config(cfg)) if tc.baseline_share > 0 else None
    low, high = parameter_bounds(cfg.dynamics)
    env = LaneChangeVectorEnv(e, scenario, training_env_config(cfg))
    act_key = jax.random.fold_in(jax.random.key(draw), 1)
    scale = cfg.reward.training_scale  # Sec. 3: rewards x 1e-3 in training
    ratio = cfg.agent.updates_per_transition
    decision_s = cfg.dynamics.dt * cfg.dynamics.decision_steps  # s between two decisions
    k_calls = tc.updates_per_call
    ready_at = max(cfg.agent.learning_starts, cfg.agent.batch_size)
    wall0 = time.perf_counter() - (float(rows[-1]["wall_s"]) if rows else 0.0)
    if average is not None:  # k_calls updates at rate r move the average 1 - (1 - r)^k of the way
        polyak, average_step = jax.jit(optax.incremental_update), np.float32(1 - (1 - tc.policy_average_rate) ** k_calls)

    def judged():
        """The networks the checks, keep_best and the exam judge: the online ones or their average."""
        return state if average is None else state._replace(actor=average[0], critic=average[1])

    def save() -> None:
        payload = policy_payload(cfg, judged(), scenario, counters["episode"])
        best_doc = None if best is None else {"successes": best["score"][0], "mean_return": best["score"][-1],
                                              "score": list(best["score"]), "episode": best["payload"]["episode"]}
        write_msgpack(ckpt_path, CHECKPOINT_FORMAT, {
            "policy": payload, "train_state": jax.device_get(_to_state_dict(state)), "replay": buffer.state_dict(),
            "counters": counters, "run": run_info, "best": best_doc,
            "average": None if average is None else jax.device_get(
                {"actor": _to_state_dict(average[0]), "critic": _to_state_dict(average[1])}),
            "candidates": [{"score": list(c["score"]), "episode": c["episode"]} for c in candidates],
            "check_average": check_sum if check_sum["episodes"] else None,
            "failed_starts": failed_starts,
        })
        write_msgpack(policy_path, POLICY_FORMAT, payload if best is None else best["payload"])
        kept = {candidate_path(run_dir, c["episode"]) for c in candidates}
        for path in (run_dir / CANDIDATES_DIR).glob("check-*.msgpack"):  # dropped: the checkpoint no longer needs them
            if path not in kept:
                path.unlink()

    def run_check(episode: int) -> dict[str, Any]:
        """The check of the judged networks (``judged``); keeps them as the best when ``train.keep_best`` says so."""
        nonlocal best
        nets = judged()
        live = Policy(cfg, nets.actor, nets.critic, scenario, algo, episode, agent=agent)
        checks = run_checks(live, scenario, cfg, check_starts)
        greedy = checks[0]
        score = greedy["check_score"] = check_score(checks, baseline, measures=measures)
        if baseline is not None:
            greedy["check_metrics"] = check_means(checks, baseline)
        for term, target, floor, ceiling in duals:  # the multipliers' step
            measure = dual_measure(term, checks, baseline)
            if measure is not None:
                counters[f"{term}_weight"] = dual_update(counters[f"{term}_weight"], *measure, target, tc.dual_rate,
                                                         floor, ceiling)
        summed = average_first is not None and episode >= average_first
        new_best = tc.keep_best and (best is None or score >= best["score"])
        payload = jax.device_get(policy_payload(cfg, nets, scenario, episode)) if summed or new_best else None
        if summed:
            for name in ("actor", "critic"):
                tree = jax.tree.map(lambda a: np.asarray(a, np.float64), payload[name])
                check_sum[name] = tree if check_sum[name] is None else jax.tree.map(np.add, check_sum[name], tree)
            check_sum["episodes"].append(episode)
        if new_best:
            best = {"score": score, "payload": payload}
            write_msgpack(best_path, POLICY_FORMAT, payload)
        if tc.exam_episodes:
            entry: dict[str, Any] = {"score": score, "episode": episode}
            ranked = rank_candidates(candidates + [entry], tc.exam_candidates, pinned=start_episode)
            if any(c is entry for c in ranked):
                entry["payload"] = payload if payload is not None else jax.device_get(
                    policy_payload(cfg, nets, scenario, episode))
                write_msgpack(candidate_path(run_dir, episode), POLICY_FORMAT, entry["payload"])
            candidates[:] = ranked
        return greedy

    def exam_policy(c: dict[str, Any]) -> Policy:
        """A candidate's policy, restored from its payload into the agent's structures."""
        path = (average_candidate_path(run_dir) if c["episode"] == AVERAGE_EPISODE
                else candidate_path(run_dir, c["episode"]))
        return Policy(cfg, restore_tree(state.actor, c["payload"]["actor"], "a candidate's actor", path),
                      restore_tree(state.critic, c["payload"]["critic"], "a candidate's critic", path),
                      scenario, algo, c["episode"], agent=agent)

    def run_exam() -> None:
        """``train.exam_episodes``: re-score the candidates on the exam's starts; the best is the run's policy."""
        exam_baseline = check_baseline(scenario, cfg, *exam_starts) if tc.check_success == "criteria" else None
        pool = list(candidates)
        if check_sum["episodes"]:  # train.exam_average_from: the checks' mean, with a check score of its own
            n = len(check_sum["episodes"])
            payload = {**candidates[0]["payload"], "episode": AVERAGE_EPISODE, **{
                name: jax.tree.map(lambda a: (a / n).astype(np.float32), check_sum[name])
                for name in ("actor", "critic")}}
            write_msgpack(average_candidate_path(run_dir), POLICY_FORMAT, payload)
            entry = {"episode": AVERAGE_EPISODE, "payload": payload}
            entry["score"] = check_score(run_checks(exam_policy(entry), scenario, cfg, check_starts), baseline,
                                         measures=measures)
            pool.append(entry)
        results = []
        ensembles = max(0, min(tc.exam_ensemble, len(pool)) - 1)  # train.exam_ensemble: n = 2 .. N of the pool
        exam_bar = _progress(progress, len(pool) + ensembles, 0, unit="policy", desc="exam")

        def exam_scores(policy: Policy) -> dict[str, Any]:
            """A candidate's row of exam.json after its episode and check score: its scores on the exam's starts."""
            checks = run_checks(policy, scenario, cfg, exam_starts)
            if exam_bar is not None:
                exam_bar.update(1)
            return {"exam_score": list(check_score(checks, exam_baseline, measures=measures)),
                    "exam_successes": sum(bool(x["success"]) for x in checks),
                    **({f"exam_{name}": mean for name, mean in check_means(checks, exam_baseline).items()}
                       if exam_baseline is not None else {})}

        for c in pool:
            results.append({
                "episode": c["episode"], "check_score": list(c["score"]),
                **({"average_of": check_sum["episodes"]} if c["episode"] == AVERAGE_EPISODE else {}),
                **exam_scores(exam_policy(c)),
            })
        payloads = [c["payload"] for c in pool]
        for members in ensemble_members(results, tc.exam_ensemble):  # train.exam_ensemble: the n best together
            results.append({
                "episode": ensemble_episode(len(members)), "check_score": results[members[0]]["check_score"],
                "members": [results[i]["episode"] for i in members],
                **exam_scores(Policy.ensemble([exam_policy(pool[i]) for i in members])),
            })
            payloads.append(ensemble_payload([payloads[i] for i in members]))
        if exam_bar is not None:
            exam_bar.close()
        winner = exam_winner(results, tc.exam_tolerance, tc.exam_floor, tc.exam_order)  # lanes checks: no tolerance
        write_msgpack(policy_path, POLICY_FORMAT, payloads[winner])
        doc = {"episodes": counters["episode"], "exam_episodes": tc.exam_episodes,
               "exam_tolerance": tc.exam_tolerance, "exam_floor": tc.exam_floor, "exam_order": tc.exam_order,
               "exam_ensemble": tc.exam_ensemble,
               "seeds": exam_starts[0],
               "baseline": exam_baseline, "policy_episode": results[winner]["episode"], "candidates": results}
        atomic_write_bytes(run_dir / EXAM_NAME, (json.dumps(doc, indent=2) + "\n").encode())

    if tc.keep_best and tc.init_policy and not resume:
        run_check(0)  # a fine-tune keeps its starting policy unless a check beats it
    bar = _progress(progress, total_episodes, counters["episode"])
    smoothed = float(rows[-1]["return"]) if rows else None
    last_success: Any = "-"
    with _Stop() as stop:
        while counters["episode"] < total_episodes:
            ep0 = counters["episode"]
            n_active = min(e, total_episodes - ep0)
            eps = epsilon_at(cfg, ep0)
            options = {"perturb": True} if tc.perturb_starts else None  # None: traffic.perturb_on_reset decides
            starts, replayed, failed_starts = draw_failed_starts(
                failed_starts, [env_seed(draw, ep0 + i) for i in range(e)], n_active, tc.failed_start_share,
                np.random.default_rng([draw, 3, ep0]))
            obs, _ = env.reset(seed=starts, options=options)
            share = baseline_share_at(tc, ep0, total_episodes)
            driven = baseline_slots(n_active, e, share)  # train.baseline_share: the demonstrator's slots
            if driven.any():
                demonstrator.reset_batch(e)
            held = driven if tc.baseline_filter == "criteria" else np.zeros(e, bool)  # stored as their episodes end
            held_rows: list[dict] = []
            spell, longest = np.zeros(e), np.zeros(e)  # s off the ideal lane at the decisions (criterion 3)
            end_obs = np.zeros_like(obs)
            alive = np.arange(e) < n_active
            ret = np.zeros(e)
            terms = np.zeros((e, len(TERM_NAMES)))
            penalty, length = np.zeros(e), np.zeros(e, np.int64)
            flags = {name: np.zeros(e, bool) for name in ("collision", "boundary_exit", "end_of_section")}
            losses: list[dict] = []
            t_round = time.perf_counter()
            updates_before = counters["update_calls"] * k_calls
            while alive.any():
                k, x = agent.act(state.actor, state.critic, obs, act_key, np.float32(eps), np.int32(counters["vstep"]))
                counters["vstep"] += 1
                k, x = np.asarray(k), np.asarray(x)
                if driven.any():  # its transitions are stored as the agent's (off-policy data)
                    k, x = baseline_actions(k, x, *demonstrator.act_batch(obs, vehicle_state(env.sim)), driven, low, high)
                if held.any():
                    spell = np.where(env.sim.lanes[:, 0] != env.sim.ideal_lanes, spell + decision_s, 0.0)
                    longest = np.maximum(longest, spell)
                obs_next, _, terminated, truncated, info = env.step((k, x[np.arange(e), k]))
                final = obs_next
                if "_final_obs" in info:  # same-step autoreset: the ended episodes' true last observation
                    final = np.where(info["_final_obs"][:, None], info["final_obs"], obs_next)
                costs = {"costs": np.stack([info["reward_terms"][d[0]] for d in duals], 1)} if duals else {}
                demo = {"demo": driven.astype(np.float32)} if demonstrations else {}
                step_rows = dict(obs=obs, k=k, params=x, reward=(info["reward_total"] * scale).astype(np.float32),
                                 next_obs=final, terminated=terminated.astype(np.float32), **costs, **demo)
                stored = alive & ~held
                buffer.add(**{key: v[stored] for key, v in step_rows.items()})
                if held.any():
                    held_rows.append({"slot": np.flatnonzero(alive & held),
                                      **{key: v[alive & held] for key, v in step_rows.items()}})
                n_new = int(stored.sum())
                counters["transitions"] += n_new
                ret += np.where(alive, info["reward_total"], 0.0)
                terms += np.where(alive[:, None], np.stack([info["reward_terms"][t] for t in TERM_NAMES], 1), 0.0)
                penalty += np.where(alive, info["terminal_penalty"], 0.0)
                length += alive
                for name, arr in flags.items():
                    arr |= alive & info[name]
                if track_ends:
                    ended = alive & (terminated | truncated)
                    end_obs[ended] = final[ended]
                alive = alive & ~(terminated | truncated)
                obs = obs_next
                if len(buffer) >= ready_at:
                    counters["pending"] += n_new * ratio
                    while counters["pending"] >= k_calls:
                        rng = np.random.default_rng([draw, 2, counters["update_calls"]])
                        batch = buffer.sample(rng, cfg.agent.batch_size, k_calls)
                        if duals:
                            batch = dual_rewards(batch, np.array(
                                [(counters[f"{d[0]}_weight"] - d[2]) * scale for d in duals]))
                        state, metrics = agent.update_many(state, batch, anchor)
                        if average is not None:
                            average = polyak((state.actor, state.critic), average, average_step)
                        losses.append(metrics)
                        counters["update_calls"] += 1
                        counters["pending"] -= k_calls
            counters["episode"] = ep0 + n_active
            kept = held & ~flags["collision"] & ~flags["boundary_exit"] & (longest <= LINGER_LIMIT_S)
            for chunk in held_rows:  # train.baseline_filter: the demonstrator's episodes that passed criteria 1 and 3
                mask = kept[chunk.pop("slot")]
                buffer.add(**{key: v[mask] for key, v in chunk.items()})
                counters["transitions"] += int(mask.sum())
                counters["pending"] += int(mask.sum()) * ratio if len(buffer) >= ready_at else 0
            if replay_failed:
                if track_ends:
                    failed = flags["collision"] | flags["boundary_exit"] | ~ends_centred(end_obs, cfg)
                else:  # "greedy": the start again, greedily, after its round
                    nets, perturbed = judged(), tc.perturb_starts or cfg.traffic.perturb_on_reset  # as ``options``
                    reruns = criteria_check(Policy(cfg, nets.actor, nets.critic, scenario, algo, ep0 + n_active,
                                                   agent=agent), scenario, training_env_config(cfg),
                                            starts[:n_active], [perturbed] * n_active)
                    failed = np.array([not r["success"] for r in reruns] + [False] * (e - n_active))
                failed_starts = add_failed_starts(failed_starts, starts[:n_active], failed[:n_active],
                                                  tc.failed_start_pool)
            round_s = time.perf_counter() - t_round
            updates = counters["update_calls"] * k_calls
            loss = {key: float(np.mean([float(m[key]) for m in losses])) if losses else math.nan
                    for key in ("critic_loss", "actor_loss")}
            greedy = None
            if counters["episode"] // tc.eval_every > ep0 // tc.eval_every or counters["episode"] == total_episodes:
                greedy = run_check(counters["episode"])
                last_success = (int(greedy["success"]) if tc.check_episodes == 1
                                else f"{greedy['check_score'][0]}/{tc.check_episodes}")
            wall = time.perf_counter() - wall0
            for i in range(n_active):
                row = {
                    "episode": ep0 + i + 1, "return": float(ret[i]),
                    **{f"term_{t}": float(terms[i, j]) for j, t in enumerate(TERM_NAMES)},
                    "terminal_penalty": float(penalty[i]), "length": int(length[i]),
                    **{name: int(arr[i]) for name, arr in flags.items()},
                    "epsilon": eps, **loss, "updates": updates, "transitions": counters["transitions"],
                    "updates_per_s": (updates - updates_before) / round_s, "wall_s": wall,
                    **{f"{d[0]}_weight": counters[f"{d[0]}_weight"] for d in duals},
                    **({"start_seed": starts[i], "replayed_start": int(replayed[i]), "start_failed": int(failed[i])}
                       if replay_failed else {}),
                    **({"baseline_episode": int(driven[i])} if demonstrator is not None else {}),
                    **({"baseline_kept": int(kept[i] or not held[i])} if tc.baseline_filter == "criteria" else {}),
                    **_greedy_columns(greedy if i == n_active - 1 else None),
                }
                writer.add(row)
                smoothed = row["return"] if smoothed is None else 0.95 * smoothed + 0.05 * row["return"]
            writer.flush()
            if bar is not None:
                bar.update(n_active)
                bar.set_postfix(ret=f"{smoothed:.0f}", success=last_success,
                                upd_s=f"{(updates - updates_before) / round_s:.0f}", refresh=False)
            if counters["episode"] // tc.checkpoint_every > ep0 // tc.checkpoint_every or stop.requested:
                save()
            if stop.requested:
                if bar is not None:
                    bar.close()
                writer.close()
                import sys

                print(f"checkpoint at episode {counters['episode']} saved in {run_dir}; continue with --resume",
                      file=sys.stderr)
                raise KeyboardInterrupt(f"checkpoint at episode {counters['episode']} saved in {run_dir}; "
                                        "continue with --resume")
    save()
    if bar is not None:
        bar.close()
    writer.close()
    if tc.exam_episodes and candidates:
        run_exam()
    return run_dir


def _to_state_dict(state) -> dict:
    from flax import serialization

    return serialization.to_state_dict(state)


# ---------------------------------------------------------------------------
# Run directories: finished, reused, resumed
# ---------------------------------------------------------------------------


def episodes_done(run_dir: str | Path) -> int:
    """Episodes a run directory's scalars.csv records (0 when there is none)."""
    path = Path(run_dir) / "scalars.csv"
    if not path.exists():
        return 0
    with path.open() as fh:
        return max(0, sum(1 for line in fh if line.strip()) - 1)


def run_finished(cfg: Config, run_dir: str | Path, episodes: int) -> bool:
    """Whether one run (no refine stages) has trained ``episodes`` episodes and, with ``train.exam_episodes``,
    held that exam after them (a resumed run may ask for another exam size: it holds the exam again).
    A finished run trained with another config (``learning_differences``) is a ``UsageError``."""
    if episodes_done(run_dir) < episodes:
        return False
    if cfg.train.exam_episodes:
        try:
            exam = json.loads((Path(run_dir) / EXAM_NAME).read_text())
            if not (exam["episodes"] >= episodes and exam["exam_episodes"] == cfg.train.exam_episodes
                    and exam.get("exam_tolerance", 0) == cfg.train.exam_tolerance
                    and exam.get("exam_floor", 0) == cfg.train.exam_floor
                    and exam.get("exam_order", "margin") == cfg.train.exam_order
                    and exam.get("exam_ensemble", 0) == cfg.train.exam_ensemble):
                return False
        except (OSError, ValueError, KeyError, TypeError):
            return False
    _check_reused(cfg, Path(run_dir))
    try:
        digest = json.loads((Path(run_dir) / "run.json").read_text()).get("init_policy_digest")
    except (OSError, ValueError, AttributeError):
        digest = None
    _check_start(cfg, digest, Path(run_dir))
    return True


def _check_reused(cfg: Config, run_dir: Path) -> None:
    """A finished run is kept only when it was trained with ``cfg`` (as a resumed run must be): a
    `reproduce --set reward.weights.comfort=1` into the `--out` of an earlier one must not evaluate
    the earlier policies as if they were the new config's."""
    import dataclasses

    path = run_dir / "config.toml"
    try:
        stored = load_config(path)
    except (OSError, ConfigError) as err:
        raise UsageError(f"{path}: a finished run's config cannot be read ({err})") from None
    cfg = dataclasses.replace(cfg, agent=dataclasses.replace(cfg.agent, algo=stored.agent.algo))  # train sets it
    diff = learning_differences(stored, cfg)
    if diff:
        raise UsageError(f"{run_dir} holds a finished run trained with another config at "
                         f"{_first_difference(diff, stored, cfg)}: choose another --out or move that run away")


def discard_unstarted(run_dir: str | Path) -> None:
    """Clear what a run interrupted before its first checkpoint left in ``run_dir`` (there is nothing to
    resume from: it starts over). Only the files ``train`` writes go; a directory with a checkpoint is left
    alone. For directories a command owns: a stage's, a curriculum source's, ``reproduce``'s runs."""
    import shutil

    from hybridlane.agents.checkpoint import BEST_POLICY_NAME, CHECKPOINT_NAME, POLICY_NAME

    run_dir = Path(run_dir)
    if (run_dir / CHECKPOINT_NAME).exists():
        return
    files = [run_dir / name for name in ("scalars.csv", "run.json", "config.toml", BEST_POLICY_NAME, POLICY_NAME, EXAM_NAME)]
    dirs = [run_dir / name for name in (CANDIDATES_DIR, "tb")]
    if any(path.exists() for path in files + dirs):
        print(f"{run_dir}: stopped before its first checkpoint, starting it over", file=sys.stderr, flush=True)
    for path in files:
        path.unlink(missing_ok=True)
    for path in dirs:
        shutil.rmtree(path, ignore_errors=True)


def refuse_a_held_run(run_dir: Path) -> None:
    """A run that does not resume must not start in a directory that holds one."""
    from hybridlane.agents.checkpoint import CHECKPOINT_NAME

    if (run_dir / CHECKPOINT_NAME).exists() or (run_dir / "scalars.csv").exists():
        raise UsageError(f"{run_dir} already holds a run: pass --resume to continue it or choose another --out")


def _policy_networks(state, cfg: Config, spec: str):
    """A trained policy's actor and critic in the shapes of ``state``'s networks, and its digest; a policy of
    another algorithm, observation scaling or decision step than ``cfg``'s is a UsageError, and so is one
    that observes a value after the 24 (the ego's speeds, the section's end) that ``cfg`` does not. One
    that observes fewer is widened (``widen_inputs``): its start behaves as it did."""
    import jax

    from hybridlane.agents.checkpoint import restore_tree
    from hybridlane.agents.pdqn import NUM_DECISIONS, PARAM_DIM
    from hybridlane.agents.policy import load_policy
    from hybridlane.sim.observation import OPTIONAL_FEATURES, extra_names

    policy = load_policy(spec)
    if policy.members:
        raise UsageError(f"train.init_policy {spec}: an ensemble of {len(policy.members)} network pairs "
                         "(train.exam_ensemble) cannot be fine-tuned; start from one of its members "
                         "(the run's candidates/check-*.msgpack)")
    theirs, ours = policy.config, cfg
    for name, a, b in (("agent.algo", policy.algo, ours.agent.algo),
                       ("observation.normalize", theirs.observation.normalize, ours.observation.normalize),
                       ("dynamics.decision_steps", theirs.dynamics.decision_steps, ours.dynamics.decision_steps)):
        if a != b:
            raise UsageError(f"train.init_policy {spec}: its {name} is {a!r}, this run's is {b!r}")
    for group in OPTIONAL_FEATURES:
        if getattr(theirs.observation, group.flag) and not getattr(ours.observation, group.flag):
            raise UsageError(f"train.init_policy {spec}: it observes observation.{group.flag}, this run does not")
    mine = extra_names(ours)
    new_rows = [i for i, n in enumerate(mine) if n not in extra_names(theirs)]
    actor_params, critic_params = jax.device_get(policy.actor_params), jax.device_get(policy.critic_params)
    if new_rows:
        actor_params, critic_params = (widen_inputs(tree, new_rows, len(mine) - len(new_rows), params_after)
                                       for tree, params_after in ((actor_params, 0),
                                                                  (critic_params, NUM_DECISIONS * PARAM_DIM)))
    actor = restore_tree(state.actor, actor_params, "the policy's actor", Path(spec))
    critic = restore_tree(state.critic, critic_params, "the policy's critic", Path(spec))
    return actor, critic, policy.digest()


def widen_inputs(tree: dict, new_rows: list[int], old_extras: int, params_after: int) -> dict:
    """A network's parameters with zero weights for new observed values after the 24 (Net2Net's
    function-preserving widening, Chen et al. 2016): the first dense layer's kernel reads [encoded S1, S2,
    extras, then ``params_after`` action parameters (the critic's 3 x 2)], and each index of ``new_rows`` (among
    the widened extras) gets a zero row, so the network computes what it did and learns the new inputs'
    weights from there. ``old_extras``: how many extras the tree already reads."""
    dense = tree["params"]["Dense_0"]
    kernel = np.asarray(dense["kernel"])
    first_extra = kernel.shape[0] - params_after - old_extras
    rows = list(kernel[:first_extra])
    old = iter(kernel[first_extra:first_extra + old_extras])
    for i in range(old_extras + len(new_rows)):
        rows.append(np.zeros_like(kernel[0]) if i in new_rows else next(old))
    rows += list(kernel[kernel.shape[0] - params_after:])
    params = dict(tree["params"], Dense_0=dict(dense, kernel=np.stack(rows)))
    return dict(tree, params=params)


def _initial_networks(state, cfg: Config, spec: str):
    """``train.init_policy``: the training state with the online and target networks of a trained policy."""
    import jax

    actor, critic, digest = _policy_networks(state, cfg, spec)

    def own(tree):  # the update donates its state: online and target networks must not share buffers
        return jax.tree.map(lambda a: jax.numpy.array(a, copy=True), tree)

    state = state._replace(actor=own(actor), critic=own(critic), actor_target=own(actor), critic_target=own(critic))
    return state, digest


def _anchor(cfg: Config, state):
    """``agent.anchor_weight`` / ``anchor_k_weight``: the start's networks (``train.init_policy``), else None.

    Read from the policy file on a fresh start and on a resume alike (``_check_start`` makes sure that
    a resumed run's start is still the policy it started from), in the shapes of ``state``'s networks."""
    ac = cfg.agent
    if not (ac.anchor_weight > 0 or ac.anchor_k_weight > 0):
        return None
    if not cfg.train.init_policy:
        raise UsageError("agent.anchor_weight and agent.anchor_k_weight hold a run near its start: they need "
                         "train.init_policy")
    import jax

    from hybridlane.agents.pdqn import Anchor

    actor, critic, _ = _policy_networks(state, cfg, cfg.train.init_policy)
    return Anchor(*(jax.tree.map(jax.numpy.asarray, tree) for tree in (actor, critic)))


def _check_start(cfg: Config, digest: str | None, run_dir: Path) -> None:
    """A run that started from ``train.init_policy`` is kept (reused or resumed) only while that policy is the
    one it started from: a refine stage's start is the stage before's exam winner, which a new exam (another
    ``refine.exam_episodes``) may change. Runs without a recorded digest (before session 10) pass, and so
    do runs whose start is gone or unreadable: there is nothing to compare, and the run itself is whole."""
    from hybridlane.agents.policy import load_policy

    if not (cfg.train.init_policy and digest):
        return
    try:
        start = load_policy(cfg.train.init_policy)
    except UsageError:
        return
    if start.digest() != digest:
        raise UsageError(f"{run_dir} started from another policy than {cfg.train.init_policy} holds now (a new exam "
                         "there kept another one): choose another --out or move that run away")


def _check_resume(doc: dict, cfg: Config, scenario: int, algo: str, seed: int, path: Path) -> None:
    run = doc.get("run", {})
    for name, want in (("scenario", scenario), ("algo", algo), ("seed", seed)):
        if run.get(name) != want:
            raise UsageError(f"{path}: the run has {name} {run.get(name)!r}, not {want!r}")
    try:
        import tomllib

        stored = load_config(tomllib.loads(doc["policy"]["config_toml"]))
    except (KeyError, ConfigError, ValueError) as err:
        raise UsageError(f"{path}: the stored configuration cannot be read ({err})") from None
    diff = learning_differences(stored, cfg)
    if diff:
        raise UsageError(f"{path}: the checkpoint's config differs from the requested one at "
                         f"{_first_difference(diff, stored, cfg)}")


def _first_difference(diff: list[str], stored: Config, cfg: Config) -> str:
    """``field (stored value, not requested value, and N more)`` for a non-empty ``learning_differences``."""
    first, more = diff[0], f", and {len(diff) - 1} more" if len(diff) > 1 else ""
    return f"{first} ({to_flat_dict(stored).get(first)!r}, not {to_flat_dict(cfg).get(first)!r}{more})"


def learning_differences(stored: Config, cfg: Config) -> list[str]:
    """The fields (sorted) at which a run's stored config and the requested one differ in what the run
    learned: all but ``RESUMABLE_FIELDS``, the refine and curriculum sections, and a change of exam size."""
    old, new = to_flat_dict(stored), to_flat_dict(cfg)
    return [k for k in sorted(set(old) | set(new))
            if k not in RESUMABLE_FIELDS and not k.startswith(("refine.", "curriculum.")) and old.get(k) != new.get(k)
            and not (k == "train.exam_episodes" and old.get(k) and new.get(k))]  # a new exam of the same candidates


def _greedy_columns(greedy: dict | None) -> dict:
    if greedy is None:
        return {"greedy_success": "", "greedy_return": "", "greedy_lanes": "", "greedy_ahead_of_v2": "",
                "greedy_linger_s": "", "greedy_final_offset": "", "check_successes": "", "check_mean_return": "",
                "check_comfort": "", "check_max_inverse_ttc": ""}
    ahead = "" if greedy["ahead_of_v2"] is None else int(greedy["ahead_of_v2"])
    score = greedy["check_score"]
    metrics = greedy.get("check_metrics", {"comfort": "", "max_inverse_ttc": ""})
    return {"greedy_success": int(greedy["success"]), "greedy_return": greedy["return"],
            "greedy_lanes": "-".join(map(str, greedy["lanes"])) or "none", "greedy_ahead_of_v2": ahead,
            "greedy_linger_s": greedy["linger_s"], "greedy_final_offset": greedy["final_offset"],
            "check_successes": score[0], "check_mean_return": score[-1],
            "check_comfort": metrics["comfort"], "check_max_inverse_ttc": metrics["max_inverse_ttc"]}


def _read_rows(path: Path, upto: int) -> list[dict]:
    """The scalars of episodes 1..upto of an earlier run, as the strings stored (rewritten unchanged)."""
    if not path.is_file():
        return []
    with path.open(newline="") as fh:
        return [r for r in csv.DictReader(fh) if int(r["episode"]) <= upto]


class _ScalarWriter:
    """scalars.csv (rewritten atomically on resume, then appended per round) and optional TensorBoard."""

    def __init__(self, path: Path, rows: list[dict], run_dir: Path):
        from hybridlane.agents.checkpoint import atomic_write_bytes

        self.path, self.fields, self.pending = path, None, []
        if rows:
            self.fields = list(rows[0])
            buf = io.StringIO()
            w = csv.DictWriter(buf, self.fields)
            w.writeheader()
            w.writerows(rows)
            atomic_write_bytes(path, buf.getvalue().encode())
        elif path.exists():
            path.unlink()
        try:
            from tensorboardX import SummaryWriter

            self.tb = SummaryWriter(str(run_dir / "tb"))
        except ImportError:
            self.tb = None

    def add(self, row: dict) -> None:
        self.pending.append(row)
        if self.tb is not None:
            for key, value in row.items():
                if isinstance(value, (int, float)) and key != "episode" and not (isinstance(value, float) and math.isnan(value)):
                    self.tb.add_scalar(key, value, row["episode"])

    def flush(self) -> None:
        if not self.pending:
            return
        new = self.fields is None
        if new:
            self.fields = list(self.pending[0])
        extra = [k for row in self.pending for k in row if k not in self.fields]
        if extra:  # a resumed run with new columns (e.g. a reward term added since): rewrite with the union
            from hybridlane.agents.checkpoint import atomic_write_bytes

            with self.path.open(newline="") as fh:
                old = list(csv.DictReader(fh))
            self.fields += list(dict.fromkeys(extra))
            buf = io.StringIO()
            w = csv.DictWriter(buf, self.fields, restval="")
            w.writeheader()
            w.writerows(old)
            atomic_write_bytes(self.path, buf.getvalue().encode())
        with self.path.open("a", newline="") as fh:
            w = csv.DictWriter(fh, self.fields, restval="")
            if new:
                w.writeheader()
            w.writerows(self.pending)
        self.pending = []

    def close(self) -> None:
        self.flush()
        if self.tb is not None:
            self.tb.close()


def _progress(enabled: bool, total: int, initial: int, unit: str = "ep", desc: str = "train"):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, unit=unit, desc=desc, dynamic_ncols=True)


# ---------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------
def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", type=int, required=True, choices=(1, 2, 3, 4), help="scenario of Table 3")
    p.add_argument("--algo", default=None, choices=("pdqn", "mpdqn"),
                   help="P-DQN or the multi-pass MP-DQN (default: the config's agent.algo)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of networks, exploration, replay and episodes, and of the checks' and the exam's "
                        "starts (train.draw_seed can take over the first four)")
    p.add_argument("--out", required=True, help="run directory")
    p.add_argument("--episodes", type=int, default=None, help="training episodes (default: the paper's budget)")
    p.add_argument("--preset", default=None, help="paper or default (default: default)")
    p.add_argument("--config", default=None, help="a TOML config file")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE", help="override a config value")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoint")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def prepare_jax() -> None:
    """Before JAX is first imported: one XLA thread (``ONE_XLA_THREAD``) and the compilation cache."""
    os.environ.setdefault("XLA_FLAGS", ONE_XLA_THREAD)
    from hybridlane.agents import enable_compilation_cache

    enable_compilation_cache()


def run(args: argparse.Namespace) -> int:
    prepare_jax()
    if args.episodes is not None and args.episodes < 1:
        raise UsageError(f"--episodes must be at least 1, got {args.episodes}")
    if args.seed < 0:
        raise UsageError(f"--seed must be non-negative, got {args.seed}")
    stored = Path(args.out) / "config.toml"
    if args.resume and args.config is None and args.preset is None and not args.set and stored.is_file():
        cfg = load_config(stored)  # resume with the run's own config
    else:
        cfg = with_overrides(load_config(args.config, args.preset), args.set)
    # --episodes is every training's budget here, the curriculum's source scenario's too (a short try stays short)
    from hybridlane.experiments.refine import train_and_refine

    run_dir = train_and_refine(cfg, args.scenario, args.algo or cfg.agent.algo, args.seed, args.out,
                               episodes=args.episodes, resume=args.resume, progress=not args.no_progress,
                               source_episodes=args.episodes)
    print(run_dir)
    return 0
