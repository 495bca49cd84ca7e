"""The agent issue's criteria (issue 4), checked on evaluation results (evaluate.py).

``episode_checks`` checks one recorded episode (an ``EpisodeTable``, record.py);
``check_criteria`` counts, over a policy's unperturbed episode and every perturbed one,
how many episodes pass each criterion, whether it holds (every episode passes), and
compares the policy with MOBIL+IDM evaluated on the same episodes. Every quantity is a
NumPy expression over the episode's physics steps; lanes are Eq. 5's (the lane of the
ego's centre), so "crossing the lane line" is a step whose lane differs from the step
before.

1. ``safe``: no collision and no boundary exit (metrics.py, the bodies' geometry).
2. ``lanes``: the lanes entered, in order, are ``train.EXPECTED_LANES[scenario]``, the
   last step's lane is its ideal lane (n_0*, Eq. 7, the table's ``ideal_lane``), and the
   ego's centre ends within ``train.success_offset`` of that lane's centre
   (as ``train.episode_success``).
3. ``no_lingering``: every spell off the ideal lane lasts at most ``LINGER_LIMIT_S``
   (15 s): from the first step whose ideal lane differs from the ego's lane to the first
   step where they agree again (the ego crossed, or the ideal lane switched back), or to
   the episode's last step. A spell ended by the ideal lane switching back counts too: the
   ego had that long to cross and did not (``train.greedy_episode`` counts the same spells,
   at the resolution of its decision steps).
4. ``v2``: at the first crossing, ``dy = y_ego - y_V2`` (Table 3's V2, ``train.V2_INDEX``):
   ``ahead`` when dy > 0 (passed V2 first, the paper's Fig. 6), else ``behind`` (merged
   behind it); ``alongside`` when ``|dy| < road.vehicle_length``, which fails. An
   episode without a crossing fails too (every scenario expects one).
5. ``time_gap`` (scenarios 2 and 4 only, ``TIME_GAP_SCENARIOS``): *settled* is the
   last ``SETTLED_S`` (15 s) of the episode, the steps with ``time >= t_end - 15``. The
   time gap to the current-lane leader (the nearest vehicle ahead in the ego's lane) is
   ``(dy - d_s) / v_y0``, with ``dy`` centre to centre and ``d_s`` =
   ``reward.standstill_distance``. That is what ``reward.tau`` means in Eq. 15-16 and in
   ``sim/rewards.desired_speed``: below the headway R3's desired speed is
   ``(dy - d_s) / tau`` on the centre-to-centre gap, so an ego at its desired speed has
   exactly this time gap equal to tau (and IDM's T = tau with s0 = d_s - length on the
   bumper gap is the same equilibrium). The bumper reading ``(dy - length) / v_y0`` would
   put that perfect follower at ``tau + (d_s - length) / v`` (2.8 s at 6 m/s, outside the
   band). Passes when every settled step has a leader, a positive speed, and a time gap
   within ``TIME_GAP_TOLERANCE`` (25%) of tau.
6. ``comparison``: the policy's mean comfort C (Eq. 29) and mean maximum inverse TTC
   (Eq. 30) over the perturbed episodes (``summary["metrics"]``) both below MOBIL+IDM's.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from hybridlane.config import Config
from hybridlane.experiments.metrics import boundary_exit, collision, leader_gaps
from hybridlane.experiments.record import EpisodeTable
from hybridlane.experiments.checks import EXPECTED_LANES, V2_INDEX

LINGER_LIMIT_S = 15.0
SETTLED_S = 15.0
TIME_GAP_TOLERANCE = 0.25
TIME_GAP_SCENARIOS = (2, 4)
EPISODE_CRITERIA = ("safe", "lanes", "no_lingering", "v2", "time_gap")
CRITERIA = EPISODE_CRITERIA + ("comparison",)
CHECKS_KEY = "criteria_checks"  # EvaluationResult.extras key of the per-episode checks
TITLES = {
    "safe": "1. no collision, no exit", "lanes": "2. lanes, ends centred", "no_lingering": "3. no lingering",
    "v2": "4. not alongside V2", "time_gap": "5. settled time gap", "comparison": "6. below MOBIL+IDM (C, ITTC)",
}


def episode_checks(table: EpisodeTable, scenario: int, cfg: Config, row: dict[str, Any] | None = None) -> dict:
    """Criteria 1-5 on one episode. ``row`` (the episode's ``per_episode`` row of an evaluation)
    supplies the collision and boundary-exit flags; without it they are computed from the table."""
    if scenario not in EXPECTED_LANES:
        raise ValueError(f"unknown scenario {scenario!r}: choose 1, 2, 3 or 4")
    t = table.pivot("time")[:, 0]
    lane = table.pivot("lane")[:, 0]
    ideal = table.pivot("ideal_lane")[:, 0]
    x, y, vy = table.pivot("x")[:, 0], table.pivot("y"), table.pivot("vy")[:, 0]
    road = cfg.road
    out: dict[str, Any] = {}

    # 1. safety
    if row is not None:
        out["collision"], out["boundary_exit"] = bool(row["collision"]), bool(row["boundary_exit"])
    else:
        out["collision"], out["boundary_exit"] = collision(table, cfg), boundary_exit(table, cfg)
    out["safe"] = not (out["collision"] or out["boundary_exit"])

    # 2. lanes entered, ending centred in the ideal lane
    crossings = np.flatnonzero(lane[1:] != lane[:-1]) + 1
    out["lanes_entered"] = tuple(int(v) for v in lane[crossings])
    out["change_times"] = tuple(float(v) for v in t[crossings])
    out["final_lane"], out["final_ideal_lane"] = int(lane[-1]), int(ideal[-1]) if np.isfinite(ideal[-1]) else None
    centre = (ideal[-1] - 0.5) * road.lane_width
    out["final_offset"] = float(abs(x[-1] - centre))
    out["lanes"] = bool(out["lanes_entered"] == EXPECTED_LANES[scenario] and out["final_lane"] == out["final_ideal_lane"]
                        and out["final_offset"] <= cfg.train.success_offset)

    # 3. spells off the ideal lane
    off = (lane != ideal) & np.isfinite(ideal)
    edges = np.diff(np.concatenate(([0], off.astype(np.int8), [0])))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)  # stop: first step back on
    waits = t[np.minimum(stops, len(t) - 1)] - t[starts]
    out["linger_s"] = float(waits.max(initial=0.0))
    out["no_lingering"] = out["linger_s"] <= LINGER_LIMIT_S

    # 4. where V2 was at the first crossing
    if crossings.size and y.shape[1] > V2_INDEX:
        dy = float(y[crossings[0], 0] - y[crossings[0], V2_INDEX])
        out["v2_dy"], out["v2_relation"] = dy, "ahead" if dy > 0 else "behind"
        out["alongside"] = abs(dy) < road.vehicle_length
    else:
        out["v2_dy"], out["v2_relation"], out["alongside"] = float("nan"), None, False
    out["v2"] = out["v2_relation"] is not None and not out["alongside"]

    # 5. settled time gap to the current-lane leader, (dy - d_s) / v_y0 (centre to centre, Eq. 15-16)
    settled = t >= t[-1] - SETTLED_S
    dy_leader = leader_gaps(table, cfg) + road.vehicle_length  # inf without a leader
    with np.errstate(divide="ignore", invalid="ignore"):
        gap = np.where(np.isfinite(dy_leader) & (vy > 0), (dy_leader - cfg.reward.standstill_distance) / vy, np.nan)
    window = gap[settled]
    defined = window[np.isfinite(window)]
    out["time_gap_min"] = float(defined.min()) if defined.size else float("nan")
    out["time_gap_max"] = float(defined.max()) if defined.size else float("nan")
    out["time_gap_mean"] = float(defined.mean()) if defined.size else float("nan")
    if scenario in TIME_GAP_SCENARIOS:
        tau = cfg.reward.tau
        within = np.abs(window - tau) <= TIME_GAP_TOLERANCE * tau  # NaN (no leader, standing) is outside
        out["time_gap"] = bool(window.size and within.all())
    else:
        out["time_gap"] = None
    return out


def result_checks(result, scenario: int, cfg: Config | None = None) -> list[dict]:
    """Every episode's ``episode_checks`` of an ``EvaluationResult`` (index 0 = unperturbed): the
    ones ``attach_checks`` stored, else computed from ``result.tables`` (``evaluate(..., keep_tables=True)``)."""
    stored = result.extras.get(CHECKS_KEY)
    if stored is not None:
        return stored
    if len(result.tables) != len(result.per_episode):
        raise ValueError(f"the result keeps {len(result.tables)} of its {len(result.per_episode)} episodes' tables: "
                         "evaluate with keep_tables=True (or attach_checks before dropping them)")
    cfg = result.config if cfg is None else cfg
    return [episode_checks(table, scenario, cfg, row) for table, row in zip(result.tables, result.per_episode)]


def attach_checks(result, scenario: int, cfg: Config | None = None) -> list[dict]:
    """Store every episode's checks in ``result.extras`` and keep only the unperturbed episode's
    table (what ``evaluate`` keeps by default), so that many results fit in memory."""
    checks = result_checks(result, scenario, cfg)
    result.extras[CHECKS_KEY] = checks
    result.tables = result.tables[:1]
    return checks


def _same_episodes(a: dict[str, Any], b: dict[str, Any]) -> None:
    for key in ("scenario", "episodes", "seed"):
        if a.get(key) != b.get(key):
            raise ValueError(f"the policy and the baseline ran different episodes ({key}: {a.get(key)} and {b.get(key)})")


def check_criteria(policy_result, baseline_result, scenario: int, cfg: Config | None = None) -> dict[str, Any]:
    """Criteria 1-6 for a policy's evaluation beside MOBIL+IDM's on the same episodes.

    Returns ``{"scenario", "episodes" (all, the unperturbed one included), "holds" (every
    criterion that applies holds), "criteria": {name: {"passed", "of", "holds", ...numbers}},
    "per_episode": [episode_checks, ...]}``. A criterion that does not apply to the scenario
    (5 outside scenarios 2 and 4) has ``passed`` and ``holds`` None. ``cfg`` defaults to the
    policy's evaluation config.
    """
    _same_episodes(policy_result.summary, baseline_result.summary)
    cfg = policy_result.config if cfg is None else cfg
    checks = result_checks(policy_result, scenario, cfg)
    n = len(checks)
    crit: dict[str, dict[str, Any]] = {}
    for name in EPISODE_CRITERIA:
        flags = [c[name] for c in checks]
        if any(f is None for f in flags):
            crit[name] = {"passed": None, "of": n, "holds": None}
        else:
            passed = int(sum(flags))
            crit[name] = {"passed": passed, "of": n, "holds": passed == n}
    crit["safe"] |= {"collisions": sum(c["collision"] for c in checks),
                     "boundary_exits": sum(c["boundary_exit"] for c in checks)}
    crit["lanes"]["max_final_offset"] = max(c["final_offset"] for c in checks)
    crit["no_lingering"]["max_linger_s"] = max(c["linger_s"] for c in checks)
    crit["v2"] |= {rel: sum(c["v2_relation"] == rel for c in checks) for rel in ("ahead", "behind")}
    crit["v2"]["alongside"] = sum(c["alongside"] for c in checks)
    lows = [c["time_gap_min"] for c in checks if np.isfinite(c["time_gap_min"])]
    highs = [c["time_gap_max"] for c in checks if np.isfinite(c["time_gap_max"])]
    crit["time_gap"] |= {"min": min(lows, default=float("nan")), "max": max(highs, default=float("nan")),
                         "tau": cfg.reward.tau}
    pm, bm = policy_result.summary["metrics"], baseline_result.summary["metrics"]
    numbers = {"comfort": pm["comfort"]["mean"], "baseline_comfort": bm["comfort"]["mean"],
               "max_inverse_ttc": pm["max_inverse_ttc"]["mean"],
               "baseline_max_inverse_ttc": bm["max_inverse_ttc"]["mean"]}
    crit["comparison"] = {"passed": None, "of": None, **numbers,
                          "holds": bool(numbers["comfort"] < numbers["baseline_comfort"]
                                        and numbers["max_inverse_ttc"] < numbers["baseline_max_inverse_ttc"])}
    return {"scenario": scenario, "episodes": n, "holds": all(c["holds"] is not False for c in crit.values()),
            "criteria": crit, "per_episode": checks}


# -- markdown ----------------------------------------------------------------------------------
def _yes(holds: bool | None) -> str:
    return "–" if holds is None else ("yes" if holds else "**no**")


def cell(name: str, entry: dict[str, Any]) -> str:
    """One criterion in a few characters: ``21/21`` (``**3/21**`` when it fails), '–' where it does not apply."""
    if name == "comparison":
        return (f"{_yes(entry['holds'])} (C {entry['comfort']:.3g} vs {entry['baseline_comfort']:.3g}, "
                f"ITTC {entry['max_inverse_ttc']:.3g} vs {entry['baseline_max_inverse_ttc']:.3g})")
    if entry["passed"] is None:
        return "–"
    text = f"{entry['passed']}/{entry['of']}"
    text = text if entry["holds"] else f"**{text}**"
    if name == "v2":
        text += f" ({entry['ahead']} ahead, {entry['behind']} behind, {entry['alongside']} alongside)"
    return text


def criteria_table(rows: Sequence[dict[str, Any]], label: str = "Agent") -> str:
    """A markdown table, one line per ``check_criteria`` result; each row may carry a
    ``controller`` (shown under ``label``) and a training ``seed`` besides the result's own keys."""
    head = [label, "Scenario", *(TITLES[n] for n in CRITERIA)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        name = str(r.get("controller", "")) + (f" (seed {r['seed']})" if "seed" in r else "")
        cells = [name, str(r["scenario"])] + [cell(n, r["criteria"][n]) for n in CRITERIA]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def details_table(result: dict[str, Any]) -> str:
    """One ``check_criteria`` result as a markdown table: criterion, passed, holds, numbers."""
    c = result["criteria"]
    numbers = {
        "safe": f"{c['safe']['collisions']} collisions, {c['safe']['boundary_exits']} boundary exits",
        "lanes": f"largest final offset {c['lanes']['max_final_offset']:.3g} m",
        "no_lingering": f"longest spell off the ideal lane {c['no_lingering']['max_linger_s']:.3g} s "
                        f"(limit {LINGER_LIMIT_S:g} s)",
        "v2": f"{c['v2']['ahead']} ahead, {c['v2']['behind']} behind, {c['v2']['alongside']} alongside",
        "time_gap": (f"settled time gap {c['time_gap']['min']:.3g}-{c['time_gap']['max']:.3g} s "
                     f"(tau {c['time_gap']['tau']:g} s +-{TIME_GAP_TOLERANCE:.0%})" if c["time_gap"]["passed"] is not None
                     else f"scenarios {' and '.join(map(str, TIME_GAP_SCENARIOS))} only"),
        "comparison": cell("comparison", c["comparison"]),
    }
    lines = ["| Criterion | Passed | Holds | Numbers |", "|---|---|---|---|"]
    for name in CRITERIA:
        e = c[name]
        passed = "–" if e["passed"] is None else f"{e['passed']}/{e['of']}"
        lines.append(f"| {TITLES[name]} | {passed} | {_yes(e['holds'])} | {numbers[name]} |")
    return "\n".join(lines)


def misses_table(result: dict[str, Any], limit: int = 20) -> str:
    """The episodes of a ``check_criteria`` result that miss any of criteria 1-5, as a markdown table:
    the episode (0 = unperturbed), what it misses and the numbers that say how (lanes entered, final
    offset, where V2 was at the crossing, the longest spell off the ideal lane, the settled time gap);
    at most ``limit`` rows, then how many more."""
    rows = []
    for i, c in enumerate(result["per_episode"]):
        missed = [name for name in EPISODE_CRITERIA if c[name] is False]
        if not missed:
            continue
        safety = [what for what, flag in (("collision", c["collision"]), ("boundary exit", c["boundary_exit"])) if flag]
        v2 = "-" if c["v2_relation"] is None else f"{c['v2_relation']} ({c['v2_dy']:+.1f} m)"
        gap = ("-" if c["time_gap"] is None or not np.isfinite(c["time_gap_min"])  # scenarios 2 and 4 only
               else f"{c['time_gap_min']:.2f}-{c['time_gap_max']:.2f}")
        lanes = ", ".join(map(str, c["lanes_entered"])) or "none"
        rows.append(f"| {i} | {', '.join(missed + safety)} | {lanes} | {c['final_offset']:.3f} | {v2} | "
                    f"{c['linger_s']:.1f} | {gap} |")
    if not rows:
        return "Every episode passes criteria 1-5."
    lines = ["| Episode | Misses | Lanes entered | Final offset (m) | V2 at the crossing | Longest spell off "
             "the ideal lane (s) | Settled time gap (s) |", "|---|---|---|---|---|---|---|"]
    lines += rows[:limit]
    if len(rows) > limit:
        lines.append(f"\n... and {len(rows) - limit} more episodes")
    return "\n".join(lines)
