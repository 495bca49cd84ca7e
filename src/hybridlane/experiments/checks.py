"""How a training run scores its policies: the greedy checks, criterion 6's reference and the exam.

Every ``train.eval_every`` episodes ``train`` runs a greedy check (``run_checks``): the unperturbed start
and ``train.check_episodes - 1`` perturbed ones, each summarised by ``greedy_episode``
(``train.check_success = "lanes"``) or scored on issue 4's criteria 1-5 (``criteria_check``,
``"criteria"``), and the check's ``check_score`` decides which policy ``train.keep_best`` keeps. With
``train.exam_episodes`` the best checks' policies (``candidate_path``) are re-scored on starts of their
own and ``exam_winner`` picks the run's policy. The seeds of the three streams of starts (training's,
the checks', the exam's) are here too, apart from each other.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hybridlane.config import Config


# Lanes the ego enters, in order, in a successful episode (Sec. 4.1): one change to lane 2,
# except scenario 3 (to lane 2, past V1, then back to lane 1 ahead of V1).
EXPECTED_LANES: dict[int, tuple[int, ...]] = {1: (2,), 2: (2,), 3: (2, 1), 4: (2,)}


V2_INDEX = 2  # Table 3's V2 (lane 2, level with the ego at t = 0) in every scenario


def greedy_episode(controller, scenario: int, cfg: Config, perturb: bool = False, seed: int = 0) -> dict[str, Any]:
    """Run one episode of ``controller`` (contract 1) and summarise what the success check needs.

    Returns return (raw), length (decision steps), collision, boundary_exit, lanes (the lanes the
    ego entered, in order), change_times (s), final_offset (m from the ideal lane's centre),
    final_lane, final_ideal_lane, ahead_of_v2 (ego ahead of Table 3's V2 when it first crossed),
    linger_s (longest spell off the ideal lane: from a lane becoming ideal to the ego crossing into it,
    to the ideal lane switching back, or to the end, as criteria.episode_checks counts it) and success.
    """
    from hybridlane.envs import LaneChangeEnv

    env = LaneChangeEnv(scenario, cfg)
    obs, info = env.reset(seed=seed, options={"perturb": perturb})
    controller.reset()
    total, length, done = 0.0, 0, False
    lane = int(np.asarray(info["vehicles"]["lane"]).reshape(-1)[0])  # reset: [1, N]
    lanes, times, ahead = [], [], None
    ideal_since = 0.0 if info["ideal_lane"] != lane else None
    linger = 0.0
    while not done:
        k, params = controller.act(obs, info)
        obs, _, terminated, truncated, info = env.step((k, params))
        done = terminated or truncated
        total += info["reward_total"]
        length += 1
        veh = info["vehicles"]
        for i in range(len(veh["t"])):  # physics steps of this decision
            now = int(veh["lane"][i, 0])
            if now != lane:
                lanes.append(now)
                times.append(float(veh["t"][i]))
                if ahead is None:
                    ahead = bool(veh["y"][i, 0] > veh["y"][i, V2_INDEX])
                if ideal_since is not None:
                    linger = max(linger, float(veh["t"][i]) - ideal_since)
                    ideal_since = None
                lane = now
        ideal = int(info["ideal_lane"])
        if ideal != lane and ideal_since is None:
            ideal_since = info["time"]
        elif ideal == lane and ideal_since is not None:  # the ideal lane switched back: that wait counts too
            linger = max(linger, info["time"] - ideal_since)
            ideal_since = None
    if ideal_since is not None:  # still waiting at the end: the wait so far counts
        linger = max(linger, info["time"] - ideal_since)
    centre = (int(info["ideal_lane"]) - 0.5) * cfg.road.lane_width
    out = {
        "return": total, "length": length, "collision": bool(info["collision"]),
        "boundary_exit": bool(info["boundary_exit"]), "lanes": tuple(lanes), "change_times": tuple(times),
        "final_offset": abs(float(veh["x"][-1, 0]) - centre), "final_lane": lane,
        "final_ideal_lane": int(info["ideal_lane"]), "ahead_of_v2": ahead, "linger_s": linger,
    }
    out["success"] = episode_success(out, scenario, cfg)
    return out


def criteria_check(controller, scenario: int, cfg: Config, seeds: list[int], perturb: list[bool]) -> list[dict]:
    """``train.check_success = "criteria"``: the check's episodes at once (``record.record_batch``, the
    same starts as ``greedy_episode``'s), each scored on criteria 1-5 (``criteria.episode_checks``).

    Each summary has ``greedy_episode``'s keys that the scalars and ``check_score`` use; ``success``
    is every criterion that applies to the scenario holding, and ``criteria`` the full checks.
    """
    from hybridlane.experiments.criteria import EPISODE_CRITERIA, episode_checks
    from hybridlane.experiments.metrics import comfort, max_inverse_ttc
    from hybridlane.experiments.record import record_batch

    out = []
    for table in record_batch(cfg, scenario, controller, seeds, perturb):
        c = episode_checks(table, scenario, cfg)
        relation = c["v2_relation"]
        out.append({
            "comfort": comfort(table), "max_inverse_ttc": max_inverse_ttc(table, cfg),
            "return": float(np.nansum(table["reward_total"])), "collision": c["collision"],
            "boundary_exit": c["boundary_exit"], "lanes": c["lanes_entered"], "change_times": c["change_times"],
            "final_offset": c["final_offset"], "final_lane": c["final_lane"],
            "final_ideal_lane": c["final_ideal_lane"], "ahead_of_v2": None if relation is None else relation == "ahead",
            "linger_s": c["linger_s"], "success": all(c[name] is not False for name in EPISODE_CRITERIA),
            "criteria": c,
        })
    return out


def check_baseline(scenario: int, cfg: Config, seeds: list[int], perturb: list[bool]) -> dict[str, float]:
    """MOBIL+IDM's mean comfort C (Eq. 29) and mean maximum inverse TTC (Eq. 30) on the check's starts:
    criterion 6's reference, measured once per run for ``train.check_success = "criteria"`` (without the
    run's safety filter, if it has one: ``evaluate.reference_config``)."""
    from hybridlane.baselines import MobilIdmController
    from hybridlane.experiments.evaluate import evaluation_config, reference_config
    from hybridlane.experiments.metrics import comfort, max_inverse_ttc
    from hybridlane.experiments.record import record_batch

    cfg = reference_config(cfg)
    mobil = MobilIdmController(cfg)
    base_cfg = evaluation_config(mobil, cfg)
    tables = record_batch(base_cfg, scenario, mobil, seeds, perturb)
    return {"comfort": float(np.mean([comfort(t) for t in tables])),
            "max_inverse_ttc": float(np.mean([max_inverse_ttc(t, base_cfg) for t in tables]))}


# train.margin_measures: criterion 6's margin in a check's score, from C's and the maximum inverse TTC's
# ratios to MOBIL+IDM's (below 1: below MOBIL+IDM). comfort_first ranks every policy below MOBIL+IDM's C
# ahead of every one above it (its margin stays under 1 there) and orders those by the inverse TTC.
MARGIN_MEASURES = {
    "both": lambda r: max(r["comfort"], r["max_inverse_ttc"]),
    "comfort": lambda r: r["comfort"],
    "comfort_first": lambda r: r["comfort"] if r["comfort"] >= 1 else r["max_inverse_ttc"] / (1 + r["max_inverse_ttc"]),
}


def comparison_margin(checks: list[dict[str, Any]], baseline: dict[str, float], measures: str = "both") -> float:
    """Criterion 6's margin (``train.margin_measures``, ``MARGIN_MEASURES``): by default the larger of the
    checks' mean C and mean maximum inverse TTC, each as a multiple of MOBIL+IDM's on the same starts;
    below 1 when the policy is below MOBIL+IDM on both."""
    means = check_means(checks, baseline)
    return float(MARGIN_MEASURES[measures]({name: means[name] / baseline[name] for name in baseline}))


def check_means(checks: list[dict[str, Any]], baseline: dict[str, float]) -> dict[str, float]:
    """The checks' mean of each measure ``baseline`` has (mean C and mean maximum inverse TTC)."""
    return {name: float(np.mean([c[name] for c in checks])) for name in baseline}


def episode_success(summary: dict[str, Any], scenario: int, cfg: Config) -> bool:
    """No collision or exit, the expected lane changes, and ending centred in the ideal lane."""
    return (not summary["collision"] and not summary["boundary_exit"]
            and tuple(summary["lanes"]) == EXPECTED_LANES[scenario]
            and summary["final_lane"] == summary["final_ideal_lane"]
            and summary["final_offset"] <= cfg.train.success_offset)


def env_seed(seed: int, episode: int) -> int:
    """The environment seed of training episode ``episode`` (its perturbation and scenario-4 profile)."""
    return (seed * 1_000_003 + episode) % (2**63)


CHECK_STREAM = 2**40  # offset of the checks' perturbed starts: no training episode reaches it


def check_seed(seed: int, j: int) -> int:
    """The seed of the success check's perturbed start ``j`` (1, 2, ...), the same at every check."""
    return env_seed(seed, CHECK_STREAM + j)


EXAM_STREAM = 2**41  # offset of the exam's perturbed starts: apart from training's and the checks'


EXAM_NAME = "exam.json"


CANDIDATES_DIR = "candidates"
AVERAGE_EPISODE = -1  # train.exam_average_from: the exam's entry for the mean of the checks' networks
ENSEMBLE_EPISODE = -1000  # train.exam_ensemble: the exam's entry for the ensemble of n candidates is this minus n


def exam_seed(seed: int, j: int) -> int:
    """The seed of the exam's perturbed start ``j`` (1, 2, ...), ``train.exam_episodes``."""
    return env_seed(seed, EXAM_STREAM + j)


def rank_candidates(candidates: list[dict[str, Any]], keep: int, pinned: int | None = None) -> list[dict[str, Any]]:
    """The ``keep`` best of ``candidates`` (dicts with ``score`` and ``episode``), best first: the higher
    check score, then the later check (as ``train.keep_best`` breaks ties). The candidate of episode
    ``pinned`` (a fine-tune's start, its check at episode 0) stays, in the last place, when it ranks lower."""
    ranked = sorted(candidates, key=lambda c: (tuple(c["score"]), c["episode"]), reverse=True)
    kept = ranked[:keep]
    start = [c for c in ranked[keep:] if c["episode"] == pinned][:1]
    return kept[:keep - 1] + start if start and keep > 0 else kept


def exam_rank(result: dict[str, Any]) -> tuple:
    """An exam row's rank without a tolerance, larger is better: the exam score, then the check score, then
    the later check."""
    return tuple(result["exam_score"]), tuple(result["check_score"]), result["episode"]


def exam_winner(results: list[dict[str, Any]], tolerance: int = 0, floor: int = 0, order: str = "margin") -> int:
    """The index of the exam's winner among ``results`` (run_exam's rows): the higher exam score, then the
    higher check score, then the later check. With criteria checks (exam scores (successes, safe, minus
    criterion 6's margin, return)) and ``tolerance`` > 0 (``train.exam_tolerance``), the candidates within
    ``tolerance`` of the best (most successes, then most safe episodes) on both successes and safe
    episodes count as tied, and among them the smaller margin wins first; with ``order`` = below_first
    (``train.exam_order``) those below MOBIL+IDM on both measures (margin < 1) win first, by successes,
    safe episodes, then margin. With ``floor`` > 0 (``train.exam_floor``) only candidates passing at least
    that many starts are tied, when any does."""
    def key(i: int) -> tuple:
        return exam_rank(results[i])

    if tolerance <= 0 or len(results[0]["exam_score"]) < 4:  # no margin to rank on (lanes checks)
        return max(range(len(results)), key=key)
    # the best candidate's own counts, not the best of each count: those may be two candidates' and leave none tied
    best_successes, best_safe = max(tuple(r["exam_score"][:2]) for r in results)
    floor = min(floor, best_successes)  # a floor no candidate reaches leaves the best
    tied = [i for i, r in enumerate(results)
            if r["exam_score"][0] >= max(best_successes - tolerance, floor)
            and r["exam_score"][1] >= best_safe - tolerance]
    if order == "below_first":  # exam_score[2] is minus the margin: below MOBIL+IDM when above -1
        return max(tied, key=lambda i: (results[i]["exam_score"][2] > -1.0, key(i)))
    return max(tied, key=lambda i: (results[i]["exam_score"][2], key(i)))


def ensemble_episode(n: int) -> int:
    """The exam's entry (its ``episode``) for the ensemble of its ``n`` best candidates (``train.exam_ensemble``)."""
    return ENSEMBLE_EPISODE - n


def ensemble_members(results: list[dict[str, Any]], largest: int) -> list[list[int]]:
    """``train.exam_ensemble``: the indices of the n best of the exam's ``results`` for n = 2 up to ``largest``
    (at most all of them), best first by ``exam_rank``; [] when ``largest`` < 2."""
    ranked = sorted(range(len(results)), key=lambda i: exam_rank(results[i]), reverse=True)
    return [ranked[:n] for n in range(2, min(largest, len(results)) + 1)]


def candidate_path(run_dir: str | Path, episode: int) -> Path:
    """Where ``train.exam_episodes`` keeps the policy of the check after ``episode`` episodes."""
    return Path(run_dir) / CANDIDATES_DIR / f"check-{episode:06d}.msgpack"


def average_candidate_path(run_dir: str | Path) -> Path:
    """Where ``train.exam_average_from`` keeps the mean of the checks' networks for the exam."""
    return Path(run_dir) / CANDIDATES_DIR / "average.msgpack"


def run_checks(controller, scenario: int, cfg: Config, starts: tuple[list[int], list[bool]]) -> list[dict]:
    """Greedy episodes of ``controller`` from ``starts`` (seeds, perturbed flags), each summarised and
    scored as ``train.check_success`` says (``criteria_check`` or ``greedy_episode``)."""
    if cfg.train.check_success == "criteria":
        return criteria_check(controller, scenario, cfg, *starts)
    return [greedy_episode(controller, scenario, cfg, perturb=p, seed=s) for s, p in zip(*starts)]


def check_score(checks: list[dict[str, Any]], baseline: dict[str, float] | None = None,
                measures: str = "both") -> tuple:
    """A check's score for ``train.keep_best``, larger is better: (successful episodes, mean return); with
    criteria checks' ``baseline`` (``check_baseline``), (successes, safe episodes, minus criterion 6's
    margin, mean return): of two checks with as many successes the safer one wins, then the one nearer
    MOBIL+IDM's C and inverse TTC (a policy that leaves the road early must not win on a low ITTC); the
    margin counts ``measures`` (``train.margin_measures``)."""
    successes, mean_return = sum(bool(c["success"]) for c in checks), float(np.mean([c["return"] for c in checks]))
    if baseline is None:
        return successes, mean_return
    safe = sum(not (c["collision"] or c["boundary_exit"]) for c in checks)
    return successes, safe, -comparison_margin(checks, baseline, measures), mean_return
