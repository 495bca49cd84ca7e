"""Table 4 and the reproduction report (``report.md`` and ``report.html``).

Input: evaluation summaries (contract 5), one per (controller, scenario, seed):
``metric -> {mean, std, min, max, ci95_low, ci95_high}`` plus collision and
boundary-exit counts. ``table4_rows`` turns them into one row per scenario and
controller with the paper's Table 4 beside ours; ``write_table4`` writes
``table4.csv`` and ``table4.md``; ``write_report`` puts tables, figures,
animations, configs, seeds, versions, hardware and wall times together, and
explains in plain words what the ``paper`` preset does.

With one seed a row's 95% interval is the evaluation's own (over episodes);
with several it is a Student-t interval over the seeds' means.
Every file is written to a temporary name and renamed.
"""

from __future__ import annotations

import csv
import html
import io
import json
import math
import os
import platform
import re
import subprocess
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from hybridlane.config import Config, preset, to_flat_dict, to_toml
from hybridlane.experiments.paper_values import PAPER_TABLE4, PAPER_TRAINING_EPISODES, paper_value

# Display names and order of the controllers in Table 4 (plots.py uses the same labels).
CONTROLLER_ORDER: tuple[str, ...] = ("mobil-idm", "pdqn-default", "pdqn-paper", "mpdqn-default", "mpdqn-paper")
DISPLAY_NAMES: dict[str, str] = {
    "mobil-idm": "MOBIL+IDM",
    "pdqn-default": "P-DQN (default)",
    "pdqn-paper": "P-DQN (paper)",
    "mpdqn-default": "MP-DQN (default)",
    "mpdqn-paper": "MP-DQN (paper)",
    "pdqn": "P-DQN",
    "mpdqn": "MP-DQN",
}

# Metrics of the table (name, unit, what it is), means over episodes.
MEAN_METRICS: tuple[tuple[str, str, str], ...] = (
    ("comfort", "m^2/s^4", "Eq. 29: mean of a_x^2 + a_y^2 over the episode"),
    ("max_inverse_ttc", "1/s", "Eq. 30: the episode's maximum inverse TTC"),
    ("lane_changes", "", "lane changes per episode"),
    ("mean_speed", "m/s", "the ego's mean longitudinal speed"),
)
COUNT_METRICS: tuple[tuple[str, str], ...] = (
    ("collisions", "episodes ending in a collision"),
    ("boundary_exits", "episodes ending with the ego off the road"),
)
# Names the evaluation may use for the same quantity (first match wins).
ALIASES: dict[str, tuple[str, ...]] = {
    "comfort": ("comfort",),
    "max_inverse_ttc": ("max_inverse_ttc", "inverse_ttc_max", "max_inv_ttc", "inverse_ttc"),
    "lane_changes": ("lane_changes", "num_lane_changes", "lane_change_count", "n_lane_changes"),
    "mean_speed": ("mean_speed", "speed_mean", "mean_vy"),
    "collisions": ("collisions", "collision_count", "collision"),
    "boundary_exits": ("boundary_exits", "boundary_exit_count", "boundary_exit"),
    "episodes": ("episodes", "num_episodes", "n_episodes"),
}

# Two-sided 95% Student-t quantiles t_{0.975, df}; beyond the table the normal 1.96.
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145,
         2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048,
         2.045, 2.042)

CSV_COLUMNS: tuple[str, ...] = (
    "scenario", "controller", "name", "seeds", "episodes", "ci_over",
    "comfort", "comfort_ci95_low", "comfort_ci95_high", "comfort_paper", "comfort_unperturbed",
    "max_inverse_ttc", "max_inverse_ttc_ci95_low", "max_inverse_ttc_ci95_high", "max_inverse_ttc_paper",
    "max_inverse_ttc_unperturbed",
    "collisions", "boundary_exits",
    "lane_changes", "lane_changes_ci95_low", "lane_changes_ci95_high",
    "mean_speed", "mean_speed_ci95_low", "mean_speed_ci95_high",
)

PLACEHOLDER = "**[PLACEHOLDER: confirmation from this project's own runs, to be supplied by the caller]**"


def display_name(label: str) -> str:
    """A reader's name for a controller label: ``pdqn-default`` -> ``P-DQN (default)``."""
    return DISPLAY_NAMES.get(label, label)


def t_quantile_975(df: int) -> float:
    """t_{0.975} with ``df`` degrees of freedom (two-sided 95%)."""
    if df < 1:
        return math.nan
    return _T975[df - 1] if df <= len(_T975) else 1.96


def mean_ci95(values: Sequence[float]) -> tuple[float, float, float]:
    """(mean, low, high): Student-t 95% interval of the mean; one value gives (v, v, v)."""
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], float)
    if len(v) == 0:
        return (math.nan, math.nan, math.nan)
    m = float(v.mean())
    if len(v) == 1:
        return (m, m, m)
    half = t_quantile_975(len(v) - 1) * float(v.std(ddof=1)) / math.sqrt(len(v))
    return (m, m - half, m + half)


# --------------------------------------------------------------------------- summaries


def _summary_dict(item: Any) -> Mapping[str, Any]:
    summary = getattr(item, "summary", item)
    if not isinstance(summary, Mapping):
        raise TypeError(f"expected an evaluation summary (a mapping), got {type(summary).__name__}")
    return summary


def _lookup(container: Mapping[str, Any] | None, name: str) -> Any:
    if not isinstance(container, Mapping):
        return None
    for key in ALIASES.get(name, (name,)):
        if key in container:
            return container[key]
    return None


def _finite(value: Any) -> float | None:
    """A float, or None for a missing/null/NaN value (summary.json writes NaN as null)."""
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _stat(summary: Mapping[str, Any], name: str, stat: str = "mean") -> float | None:
    """A metric's statistic, from ``summary["metrics"]`` (evaluate.py) or the summary's top level."""
    value = _lookup(summary.get("metrics"), name)
    if value is None:
        value = _lookup(summary, name)
    if isinstance(value, Mapping):
        return _finite(value.get(stat))
    if value is None or isinstance(value, (list, tuple, str)):
        return None
    return _finite(value) if stat == "mean" else None


def _perturbed_episodes(summary: Mapping[str, Any]) -> int | None:
    value = _lookup(summary, "episodes")
    if isinstance(value, Mapping):
        value = value.get("mean")
    return None if value is None else int(value)


def _has_unperturbed(summary: Mapping[str, Any]) -> bool:
    return isinstance(summary.get("unperturbed"), Mapping)


def _episodes(summary: Mapping[str, Any]) -> int | None:
    """Episodes evaluated: the perturbed ones plus the unperturbed one when the summary carries it."""
    n = _perturbed_episodes(summary)
    return None if n is None else n + int(_has_unperturbed(summary))


def _count(summary: Mapping[str, Any], name: str) -> float | None:
    """Episodes with the event, over every episode (the unperturbed one included).

    From ``summary["counts"]`` (evaluate.py: perturbed episodes) plus the unperturbed
    episode's flag, or a top-level count; a per-episode rate ({mean: ...}) is turned
    into a count.
    """
    value = _lookup(summary.get("counts"), name)
    if value is None:
        value = _lookup(summary, name)
    if value is None:
        return None
    if isinstance(value, Mapping):
        n, rate = _perturbed_episodes(summary), _finite(value.get("mean"))
        if rate is None or n is None:
            return None
        value = round(rate * n)
    count = float(value)
    if _has_unperturbed(summary):
        flag = _lookup(summary["unperturbed"], name)
        count += float(bool(flag)) if flag is not None else 0.0
    return count


def table4_rows(
    results: Mapping[tuple[str, int], Any],
    *,
    controllers: Sequence[str] | None = None,
    scenarios: Sequence[int] | None = None,
) -> list[dict[str, Any]]:
    """Table 4 as rows, one per scenario and controller, the paper's values beside ours.

    ``results`` maps ``(controller label, scenario)`` to an evaluation summary
    (``evaluate.summarise``'s dict, as in ``summary.json``, or a flat
    ``metric -> {mean, ...}`` dict), an ``EvaluationResult`` (its ``.summary``), or a
    list of either, one per seed. Labels: ``mobil-idm``, ``pdqn-default``,
    ``pdqn-paper``, ``mpdqn-default`` (others are kept, after these).

    Metrics are the evaluation's means (evaluate.py: over the perturbed episodes)
    with its 95% interval; with several seeds, the mean of the seeds' means and a
    t interval over seeds. ``episodes``, ``collisions`` and ``boundary_exits`` count
    every episode, the unperturbed one included, summed over seeds.
    ``<metric>_paper`` is the paper's Table 4 (MOBIL row for ``mobil-idm``, P-DQN row
    for either P-DQN preset, None for MP-DQN); ``<metric>_unperturbed`` the
    unperturbed episode's value (mean over seeds).
    """
    keys = list(results)
    labels = list(controllers) if controllers is not None else sorted(
        {c for c, _ in keys}, key=lambda c: (CONTROLLER_ORDER.index(c) if c in CONTROLLER_ORDER else 99, c))
    wanted = list(scenarios) if scenarios is not None else sorted({int(s) for _, s in keys})
    rows = []
    for scenario in wanted:
        for label in labels:
            entry = results.get((label, scenario))
            if entry is None:
                continue
            seeds = [_summary_dict(e) for e in (entry if isinstance(entry, (list, tuple)) else [entry])]
            row: dict[str, Any] = {"scenario": int(scenario), "controller": label, "name": display_name(label),
                                   "seeds": len(seeds)}
            episodes = [_episodes(s) for s in seeds]
            row["episodes"] = sum(episodes) if all(e is not None for e in episodes) else None
            row["ci_over"] = "episodes" if len(seeds) == 1 else "seeds"
            for metric, _, _ in MEAN_METRICS:
                means = [_stat(s, metric) for s in seeds]
                if len(seeds) == 1:
                    m = means[0]
                    lo, hi = _stat(seeds[0], metric, "ci95_low"), _stat(seeds[0], metric, "ci95_high")
                else:
                    m, lo, hi = mean_ci95([x for x in means if x is not None]) if any(
                        x is not None for x in means) else (None, None, None)
                row[metric], row[f"{metric}_ci95_low"], row[f"{metric}_ci95_high"] = m, lo, hi
            for metric, _ in COUNT_METRICS:
                counts = [_count(s, metric) for s in seeds]
                row[metric] = sum(counts) if all(c is not None for c in counts) else None
            for metric in PAPER_TABLE4:
                row[f"{metric}_paper"] = paper_value(metric, label, scenario)
                values = [_finite(_lookup(s.get("unperturbed"), metric)) for s in seeds]
                values = [v for v in values if v is not None]
                row[f"{metric}_unperturbed"] = float(np.mean(values)) if values else None
            rows.append(row)
    return rows


# --------------------------------------------------------------------------- stored evaluations


@dataclass
class StoredEvaluation:
    """An evaluation read back from its directory: what ``table4_rows`` and ``plots.make_figures`` use."""

    summary: dict[str, Any]
    per_episode: list[dict[str, Any]]
    tables: list[Any]  # [the unperturbed episode's EpisodeTable]
    path: Path


def _csv_cell(text: str) -> Any:
    if text in ("True", "False"):
        return text == "True"
    try:
        return float(text)
    except ValueError:
        return text


def read_evaluation(path: str | Path) -> StoredEvaluation:
    """``summary.json``, ``episodes.csv`` and ``trajectory.csv`` as ``evaluate.write_evaluation`` writes them.

    Lets a reproduction reuse finished evaluations. A missing or malformed file raises
    ``UsageError`` with one line.
    """
    from hybridlane.experiments import UsageError
    from hybridlane.experiments.record import EpisodeTable

    path = Path(path)
    try:
        with (path / "summary.json").open() as fh:
            summary = json.load(fh)
        with (path / "episodes.csv").open(newline="") as fh:
            per_episode = [{k: _csv_cell(v) for k, v in row.items()} for row in csv.DictReader(fh)]
        table = EpisodeTable.from_csv(path / "trajectory.csv")
    except FileNotFoundError as err:
        raise UsageError(f"{path}: not a finished evaluation ({Path(err.filename).name} is missing)") from None
    except json.JSONDecodeError as err:
        raise UsageError(f"{path / 'summary.json'}: not valid JSON ({err.msg})") from None
    except ValueError as err:  # EpisodeTable.from_csv's one-line message
        raise UsageError(str(err)) from None
    if not isinstance(summary, dict):
        raise UsageError(f"{path / 'summary.json'}: not an evaluation summary")
    return StoredEvaluation(summary=summary, per_episode=per_episode, tables=[table], path=path)


# --------------------------------------------------------------------------- files


def _atomic_write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "–"
    if isinstance(value, float) and value.is_integer() and digits == 0:
        return str(int(value))
    return f"{value:.{digits}f}"


def _cell(row: Mapping[str, Any], metric: str, digits: int = 3) -> str:
    m, lo, hi = row.get(metric), row.get(f"{metric}_ci95_low"), row.get(f"{metric}_ci95_high")
    text = _fmt(m, digits)
    if lo is not None and hi is not None and m is not None and np.isfinite(lo) and (lo != m or hi != m):
        text += f" ({_fmt(lo, digits)}–{_fmt(hi, digits)})"
    return text


def table4_csv(rows: Sequence[Mapping[str, Any]]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(CSV_COLUMNS), extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in CSV_COLUMNS})
    return buf.getvalue()


def table4_markdown(rows: Sequence[Mapping[str, Any]], heading_level: int = 2) -> str:
    """Table 4 in the paper's layout (controllers x scenarios, ours then [paper]) and the full rows."""
    h = "#" * heading_level
    scenarios = sorted({r["scenario"] for r in rows})
    labels = list(dict.fromkeys(r["controller"] for r in rows))
    by_key = {(r["controller"], r["scenario"]): r for r in rows}
    ci_words = sorted({r["ci_over"] for r in rows})
    out = [f"{h} Table 4: comfort and safety of MOBIL+IDM and P-DQN", ""]
    out.append("Each cell: our mean over the perturbed episodes (95% confidence interval over "
               f"{' / '.join(ci_words) or 'episodes'}) and, in brackets, the paper's Table 4 value.")
    out.append("")
    for metric, unit, what in MEAN_METRICS[:2]:
        title = "Comfort" if metric == "comfort" else "Maximum inverse TTC"
        out.append(f"**{title}** ({what}; {unit}; lower is better)")
        out.append("")
        out.append("| Controller | " + " | ".join(f"Scenario {s}" for s in scenarios) + " |")
        out.append("|---|" + "---|" * len(scenarios))
        for label in labels:
            cells = []
            for s in scenarios:
                row = by_key.get((label, s))
                if row is None:
                    cells.append("–")
                    continue
                paper = row.get(f"{metric}_paper")
                cells.append(_cell(row, metric) + (f" [{paper:.3f}]" if paper is not None else ""))
            out.append(f"| {display_name(label)} | " + " | ".join(cells) + " |")
        out.append("")
    out.append(f"{h}# Safety and behaviour per scenario and controller")
    out.append("")
    out.append("Episodes, collisions and boundary exits count every episode, the unperturbed one included "
               "(summed over seeds); lane changes and speed are means like the cells above.")
    out.append("")
    out.append("| Scenario | Controller | Seeds | Episodes | Collisions | Boundary exits | "
               "Lane changes per episode | Mean speed (m/s) |")
    out.append("|---|---|---|---|---|---|---|---|")
    for r in rows:
        out.append(
            f"| {r['scenario']} | {display_name(r['controller'])} | {r['seeds']} | {_fmt(r.get('episodes'), 0)} | "
            f"{_fmt(r.get('collisions'), 0)} | {_fmt(r.get('boundary_exits'), 0)} | "
            f"{_cell(r, 'lane_changes', 2)} | {_cell(r, 'mean_speed', 2)} |")
    out.append("")
    return "\n".join(out)


def write_table4(rows: Sequence[Mapping[str, Any]], out_dir: str | Path) -> tuple[Path, Path]:
    """Write ``table4.csv`` (one row per scenario and controller) and ``table4.md``; returns both paths."""
    out = Path(out_dir)
    return (_atomic_write(out / "table4.csv", table4_csv(rows)),
            _atomic_write(out / "table4.md", table4_markdown(rows, heading_level=1)))


# --------------------------------------------------------------------------- environment

_PACKAGES = ("hybridlane", "numpy", "jax", "jaxlib", "flax", "optax", "gymnasium", "matplotlib", "pillow",
             "tqdm", "msgpack", "tomli-w")


def environment_info() -> dict[str, str]:
    """Python, package versions, OS, CPU model and count, memory, and the git commit if any."""
    info = {"python": sys.version.split()[0], "platform": platform.platform()}
    for name in _PACKAGES:
        try:
            info[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            info[name] = "not installed"
    info["cpu_count"] = str(os.cpu_count())
    info["cpu_model"] = _cpu_model()
    mem = _meminfo_gib()
    if mem:
        info["memory"] = f"{mem:.1f} GiB"
    commit = _git_commit()
    if commit:
        info["git_commit"] = commit
    return info


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _meminfo_gib() -> float | None:
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemTotal:"):
                    return int(line.split()[1]) / 2**20
    except (OSError, ValueError):
        pass
    return None


def _git_commit() -> str | None:
    try:
        here = Path(__file__).resolve().parent
        res = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=here, capture_output=True, text=True,
                             timeout=5)
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                               capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    if res.returncode != 0:
        return None
    return res.stdout.strip() + (" (with uncommitted changes)" if dirty.stdout.strip() else "")


# --------------------------------------------------------------------------- report text

FIGURE_CAPTIONS: dict[str, str] = {
    "fig5": "Fig. 5: smoothed training return per scenario (band: spread across seeds; each preset in its own "
            "reward, so the presets' curves do not compare).",
    "fig6": "Fig. 6: space-time trajectories, longitudinal position against time for every vehicle; "
            "circles and dotted lines mark the ego's lane changes.",
    "fig7": "Fig. 7: top-down snapshots of scenario 3 around the ego's lane changes.",
    "fig8": "Fig. 8: the ego's lateral position; dashed the lane line, dotted the lane centrelines.",
    "fig9": "Fig. 9: (a) per-episode maximum inverse TTC, (b) its time series in scenario 1.",
}

PAPER_PRESET_EXPLANATION = """\
The `paper` preset is the paper as printed, read as DECISIONS.md says: a decision
every 0.1 s, gamma 0.9, no extra penalty for crashing or leaving the road, and the
end of the road section as a terminal state. Under it, the reward does not ask for
the manoeuvre the paper shows. Three things combine:

- **A horizon of about one second.** gamma 0.9 per 0.1 s step discounts anything
  more than about a second ahead, while a lane change under the 0.3 m/s^2 lateral
  bound takes about seven seconds. The agent cannot see the pay-off of the change.
- **Ending the episode is cheap.** Every reward term except the lane-changing one is
  zero or negative, so ending an episode stops the penalties. Leaving the road costs at
  most about -15 (the body leaves the road while the boundary term is still far from
  its bound), whereas driving on the centreline of a lane that is not the ideal one
  costs about -42 every 0.1 s in lane keeping (3 x 3.75^2, Eq. 17). In the trial, a
  scripted "brake and drift off the road" scored about -353, the paper's manoeuvre
  about -709.
- **Braking changes which lane is ideal.** If the ego brakes until V2 is ahead, V2
  becomes lane 2's leader at V1's speed, Eq. 7 then makes the current lane ideal, and
  the lane-keeping penalty vanishes without any lane change.

- **Nothing pays for overtaking, and R5 pays for creeping.** R3's desired speed is
  gap-based behind a close leader, so following a slow car scores as well as driving
  free; and R5 as a constant +-20 pays for any lateral speed towards the ideal lane,
  however small, so weaving back and forth across the line collects it again and again.
  Scenario 3's two lane changes need both fixed.

So a P-DQN trained on the `paper` preset learns to brake, to linger, or to leave the
road, rather than to pass V2 and change lane. The `default` preset changes only what
the paper leaves open or what measurements showed it must: a decision held over several
physics steps, a horizon that spans a lane change, a one-off penalty for a crash or a
road exit (the trial's agent then learned the paper's order in scenario 1: pass V2, then
change lane), and, for scenarios 2-4, a small reward for speed, R5 proportional to the
lateral speed, and ties of Eq. 7 keeping the ideal lane. docs/departures.md gives the
evidence for each.
"""

DIFFERENCES_TEXT = """\
The paper leaves many values open (vehicle size, free-flow speed, time step, section
length, the MOBIL and IDM parameters, the perturbation of the 100 evaluation episodes,
the leaders' acceleration profile in scenario 4); DECISIONS.md fixes them for this
project, and the exact values are in the configurations below. Absolute comfort and
inverse-TTC values depend on all of them, so they differ from the paper's. What must
hold is the comparison: P-DQN below MOBIL+IDM in comfort and in maximum inverse TTC,
with no collisions and no boundary exits. The table below checks that per scenario.
The paper gives no spread and does not say how its values aggregate the evaluation
episodes; ours are means over the perturbed episodes (table4.csv also holds the
unperturbed episode's values).
"""


def comparison_rows(rows: Sequence[Mapping[str, Any]], agent: str = "pdqn-default",
                    baseline: str = "mobil-idm") -> list[dict[str, Any]]:
    """Per scenario: does ``agent`` beat ``baseline`` on comfort and maximum inverse TTC?

    ``lower`` is True where the agent's mean is below the baseline's; ``separated`` where
    the agent's 95% upper bound is below the baseline's lower bound.
    """
    by_key = {(r["controller"], r["scenario"]): r for r in rows}
    out = []
    for scenario in sorted({r["scenario"] for r in rows}):
        a, b = by_key.get((agent, scenario)), by_key.get((baseline, scenario))
        if a is None or b is None:
            continue
        entry: dict[str, Any] = {"scenario": scenario}
        for metric in ("comfort", "max_inverse_ttc"):
            ma, mb = a.get(metric), b.get(metric)
            entry[f"{metric}_lower"] = None if ma is None or mb is None else bool(ma < mb)
            hi, lo = a.get(f"{metric}_ci95_high"), b.get(f"{metric}_ci95_low")
            entry[f"{metric}_separated"] = None if hi is None or lo is None else bool(hi < lo)
        entry["agent_safe"] = (a.get("collisions") == 0 and a.get("boundary_exits") == 0)
        out.append(entry)
    return out


def _yes_no(lower: bool | None, separated: bool | None) -> str:
    if lower is None:
        return "–"
    if not lower:
        return "no"
    return "yes, intervals apart" if separated else "yes"


def _paper_preset_numbers(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """One line per scenario on what the trained agents (paper and default presets) did in this run."""
    by_key = {(r["controller"], r["scenario"]): r for r in rows}
    lines = []
    for scenario in sorted({r["scenario"] for r in rows}):
        parts = []
        for label in ("pdqn-paper", "pdqn-default", "mpdqn-default"):
            r = by_key.get((label, scenario))
            if r is None:
                continue
            n = _fmt(r.get("episodes"), 0)
            parts.append(f"{display_name(label)}: {_fmt(r.get('collisions'), 0)} collisions and "
                         f"{_fmt(r.get('boundary_exits'), 0)} boundary exits in {n} episodes, "
                         f"{_fmt(r.get('lane_changes'), 2)} lane changes per episode, "
                         f"mean speed {_fmt(r.get('mean_speed'), 2)} m/s")
        if parts:
            lines.append(f"- Scenario {scenario}: " + "; ".join(parts) + ".")
    return lines


def config_differences(cfg: Config, base: Config | None = None) -> list[tuple[str, Any, Any]]:
    """(field, value, value in ``base``) for every field where ``cfg`` differs (base: the paper)."""
    a, b = to_flat_dict(cfg), to_flat_dict(base if base is not None else Config())
    return [(k, a[k], b.get(k)) for k in a if a[k] != b.get(k)]


def _duration(seconds: float) -> str:
    seconds = float(seconds)
    if seconds < 60:
        return f"{seconds:.1f} s"
    m, s = divmod(int(round(seconds)), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d} min"


def _rel(path: str | Path, out_dir: Path) -> str:
    p = Path(path)
    try:
        return Path(os.path.relpath(p.resolve(), out_dir.resolve())).as_posix()
    except ValueError:  # another drive
        return p.as_posix()


def _figure_items(figures: Mapping[str, Any]) -> Iterable[tuple[str, list[Path]]]:
    for key, value in figures.items():
        items = value if isinstance(value, (list, tuple)) else [value]
        paths = []
        for item in items:
            png = getattr(item, "png", item)  # a SavedFigure or a path
            paths.append(Path(png))
        yield key, paths


REPORT_TITLE = "Reproduction of P-DQN for integrated car following and lane changing"


def report_markdown(
    out_dir: str | Path,
    *,
    rows: Sequence[Mapping[str, Any]],
    figures: Mapping[str, Any] | None = None,
    animations: Mapping[str, str | Path] | None = None,
    configs: Mapping[str, Config | str | Path] | None = None,
    seeds: Sequence[int] | Mapping[str, Any] | None = None,
    wall_times: Mapping[str, float] | None = None,
    quick: bool = False,
    quick_note: str | None = None,
    paper_preset_confirmation: str | None = None,
    command: str | None = None,
    environment: Mapping[str, str] | None = None,
    notes: Sequence[str] = (),
    title: str = REPORT_TITLE,
    criteria: Sequence[Mapping[str, Any]] | None = None,
) -> str:
    """The report as markdown (``write_report`` documents the arguments)."""
    out_dir = Path(out_dir)
    env = dict(environment_info() if environment is None else environment)
    lines = [f"# {title}", ""]
    if quick:
        budgets = f"{PAPER_TRAINING_EPISODES[1]} episodes; {PAPER_TRAINING_EPISODES[4]} for scenario 4"
        lines += ["> **Quick run.** " + (quick_note or f"Training budgets are far below the paper's ({budgets}), "
                  "so the policies are barely trained: this run shows that the pipeline works, not the "
                  "paper's results.")
                  + " Run `hybridlane reproduce` without `--quick` for the full budgets (the paper's for "
                  "`paper`, 1.5 times them for `default`).", ""]
    lines += ["This report sets our reproduction beside the paper's Sec. 4 (Table 4, Figures 5-9). "
              "docs/figures.md explains how to read each figure.", ""]
    if command:
        lines += ["Command:", "", "```", command, "```", ""]

    lines.append(table4_markdown(rows, heading_level=2))
    lines += ["## Does the paper's comparison hold?", "", DIFFERENCES_TEXT.strip(), ""]
    agents = [c for c in dict.fromkeys(r["controller"] for r in rows) if c != "mobil-idm"]
    for agent in agents:
        comp = comparison_rows(rows, agent=agent)
        if not comp:
            continue
        lines += [f"{display_name(agent)} against MOBIL+IDM:", "",
                  "| Scenario | Lower comfort | Lower max inverse TTC | No collision, no exit |",
                  "|---|---|---|---|"]
        for c in comp:
            lines.append(f"| {c['scenario']} | {_yes_no(c['comfort_lower'], c['comfort_separated'])} | "
                         f"{_yes_no(c['max_inverse_ttc_lower'], c['max_inverse_ttc_separated'])} | "
                         f"{'yes' if c['agent_safe'] else 'no'} |")
        lines.append("")

    if criteria:
        from hybridlane.experiments.criteria import criteria_table

        lines += ["## Agent criteria (issue 4)", "",
                  "Episodes that pass each criterion of the agent issue, out of the unperturbed and perturbed "
                  "evaluation episodes (bold: not every episode passes; experiments/criteria.py defines them).", "",
                  criteria_table(criteria), ""]

    lines += ["## Why the `paper` preset behaves as it does", "", PAPER_PRESET_EXPLANATION.strip(), ""]
    default_cfg = (configs or {}).get("default")
    default_cfg = default_cfg if isinstance(default_cfg, Config) else preset("default")
    diffs = config_differences(default_cfg)
    if diffs:
        lines += ["The `default` preset of this run departs from the paper in:", ""]
        lines += [f"- `{k}` = {v} (paper: {p})" for k, v, p in diffs] + [""]
    numbers = _paper_preset_numbers(rows)
    if numbers:
        lines += ["What the two presets did in this run:", ""] + numbers + [""]
    lines += ["Confirmed by this project's own runs:", "",
              (paper_preset_confirmation.strip() if paper_preset_confirmation else PLACEHOLDER), ""]

    if figures:
        lines += ["## Figures", ""]
        for key, paths in _figure_items(figures):
            caption = FIGURE_CAPTIONS.get(key, key)
            lines += [f"**{caption}**", ""]
            for p in paths:
                lines += [f"![{caption}]({_rel(p, out_dir)})", ""]
    if animations:
        lines += ["## Animations", "", "Top-down view of each episode (the ego in red; the yellow stripe marks "
                  "the ideal lane). GIFs play at a multiple of real time, written on each frame.", ""]
        for label, path in animations.items():
            lines += [f"**{label}** ([{Path(path).name}]({_rel(path, out_dir)}))", "",
                      f"![{label}]({_rel(path, out_dir)})", ""]
    for note in notes:
        lines += [note, ""]

    lines += ["## Run", ""]
    if seeds is not None:
        if isinstance(seeds, Mapping):
            lines += ["Seeds:", ""] + [f"- {k}: {v}" for k, v in seeds.items()] + [""]
        else:
            lines += [f"Seeds: {', '.join(str(s) for s in seeds)}", ""]
    if wall_times:
        lines += ["| Stage | Wall time |", "|---|---|"]
        lines += [f"| {stage} | {_duration(sec)} |" for stage, sec in wall_times.items()]
        lines += [f"| **total** | **{_duration(sum(wall_times.values()))}** |", ""]
    lines += ["| Software and hardware | |", "|---|---|"] + [f"| {k} | {v} |" for k, v in env.items()] + [""]

    if configs:
        lines += ["## Configurations", "",
                  "Differences from the paper (`Config()`, the `paper` preset), then each exact configuration "
                  "as TOML (`hybridlane ... --config FILE` reads it back).", ""]
        for label, cfg in configs.items():
            lines += [f"### {label}", ""]
            if isinstance(cfg, Config):
                diffs = config_differences(cfg)
                if diffs:
                    lines += ["| Field | This config | Paper |", "|---|---|---|"]
                    lines += [f"| `{k}` | {v} | {p} |" for k, v, p in diffs] + [""]
                else:
                    lines += ["Identical to the paper preset.", ""]
                text = to_toml(cfg)
            else:
                text = Path(cfg).read_text(encoding="utf-8")
            lines += ["```toml", text.rstrip(), "```", ""]
    return "\n".join(lines)


def write_report(out_dir: str | Path, *, html_too: bool = True, **report_args: Any) -> list[Path]:
    """Write ``report.md`` (and ``report.html``) into ``out_dir``; returns the paths written.

    Keyword arguments are ``report_markdown``'s:

    - ``rows``: from ``table4_rows``;
    - ``figures``: ``{"fig5": SavedFigure | path | [paths], ...}`` (``plots.make_figures``'
      result; known keys get the paper's captions, other keys are captions themselves);
    - ``animations``: ``{label: gif path}`` (``animation.make_animations``' result);
    - ``configs``: ``{label: Config or path of a config.toml}``; the ``default`` one (else
      the preset) lists its departures from the paper;
    - ``seeds``: a list, or ``{what: seeds}``; ``wall_times``: ``{stage: seconds}``;
    - ``quick`` (bool) and ``quick_note`` (the budgets, for the banner);
    - ``paper_preset_confirmation``: our runs' confirmation of the ``paper`` preset's
      behaviour, in plain words; None leaves a marked placeholder (``PLACEHOLDER``);
    - ``command`` (shown verbatim), ``environment`` (default: ``environment_info()``),
      ``notes`` (paragraphs added after the figures), ``title``;
    - ``criteria``: ``criteria.check_criteria`` results, each with its ``controller``: the
      table "Agent criteria (issue 4)".

    Paths in the report are relative to ``out_dir``.
    """
    out = Path(out_dir)
    text = report_markdown(out, **report_args)
    paths = [_atomic_write(out / "report.md", text)]
    if html_too:
        html_text = markdown_to_html(text, title=report_args.get("title", REPORT_TITLE))
        paths.append(_atomic_write(out / "report.html", html_text))
    return paths


# --------------------------------------------------------------------------- markdown -> HTML

_INLINE = [
    (re.compile(r"!\[([^\]]*)\]\(([^)]+)\)"), r'<img alt="\1" src="\2">'),
    (re.compile(r"\[([^\]]+)\]\(([^)]+)\)"), r'<a href="\2">\1</a>'),
    (re.compile(r"\*\*(.+?)\*\*"), r"<strong>\1</strong>"),
]
_CSS = ("body{font-family:sans-serif;max-width:60rem;margin:2rem auto;padding:0 1rem;line-height:1.45}"
        "table{border-collapse:collapse;margin:0.5rem 0}td,th{border:1px solid #bbb;padding:0.2rem 0.5rem}"
        "th{background:#eee}img{max-width:100%}pre{background:#f4f4f4;padding:0.5rem;overflow-x:auto}"
        "blockquote{border-left:4px solid #E69F00;margin:0;padding:0.3rem 1rem;background:#fff8e6}")


def _inline(text: str) -> str:
    parts = re.split(r"(`[^`]*`)", text)  # code spans stay literal
    out = []
    for part in parts:
        if part.startswith("`") and part.endswith("`") and len(part) >= 2:
            out.append(f"<code>{html.escape(part[1:-1])}</code>")
            continue
        s = html.escape(part, quote=False)
        for pattern, repl in _INLINE:
            s = pattern.sub(repl, s)
        out.append(s)
    return "".join(out)


def markdown_to_html(text: str, title: str = "report") -> str:
    """HTML for the markdown this module writes: headings, paragraphs, lists, quotes, tables, code, images."""
    lines = text.splitlines()
    body: list[str] = []
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.startswith("```"):
            j = i + 1
            while j < len(lines) and not lines[j].startswith("```"):
                j += 1
            body.append("<pre><code>" + html.escape("\n".join(lines[i + 1:j])) + "</code></pre>")
            i = j + 1
            continue
        m = re.match(r"(#{1,6}) (.*)", line)
        if m:
            n = len(m.group(1))
            body.append(f"<h{n}>{_inline(m.group(2))}</h{n}>")
            i += 1
            continue
        if line.startswith("|"):
            block = []
            while i < len(lines) and lines[i].startswith("|"):
                block.append(lines[i])
                i += 1
            cells = [[c.strip() for c in row.strip().strip("|").split("|")] for row in block]
            has_head = len(cells) > 1 and all(re.fullmatch(r":?-+:?", c) for c in cells[1])
            html_rows = []
            for r, row in enumerate(cells):
                if has_head and r == 1:
                    continue
                tag = "th" if has_head and r == 0 else "td"
                html_rows.append("<tr>" + "".join(f"<{tag}>{_inline(c)}</{tag}>" for c in row) + "</tr>")
            body.append("<table>" + "".join(html_rows) + "</table>")
            continue
        if line.startswith("- "):
            items = []
            while i < len(lines) and lines[i].startswith("- "):
                item = lines[i][2:]
                i += 1
                while i < len(lines) and lines[i].startswith("  ") and lines[i].strip():
                    item += " " + lines[i].strip()
                    i += 1
                items.append(f"<li>{_inline(item)}</li>")
            body.append("<ul>" + "".join(items) + "</ul>")
            continue
        if line.startswith(">"):
            quote = []
            while i < len(lines) and lines[i].startswith(">"):
                quote.append(lines[i][1:].strip())
                i += 1
            body.append(f"<blockquote><p>{_inline(' '.join(quote))}</p></blockquote>")
            continue
        if not line.strip():
            i += 1
            continue
        para = []
        while i < len(lines) and lines[i].strip() and not re.match(r"(#{1,6} |\||- |>|```)", lines[i]):
            para.append(lines[i])
            i += 1
        body.append(f"<p>{_inline(' '.join(para))}</p>")
    return ("<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\">"
            f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>\n"
            + "\n".join(body) + "\n</body></html>\n")
