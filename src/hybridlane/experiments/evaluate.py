"""Evaluate a controller: the unperturbed episode plus N seeded perturbed ones (DECISIONS.md).

    hybridlane evaluate --controller mobil-idm --scenario 1 --episodes 100 --seed 0 --out results/eval-s1
    hybridlane evaluate --policy runs/s1 --scenario 1 --out results/pdqn-s1

Episode 0 is the unperturbed start (``reset(seed=seed)``); episode i = 1..N starts
perturbed from ``reset(seed=s_i, options={"perturb": True})`` with
``s_i = SeedSequence([seed, i]).generate_state(1)[0]``, so every episode can be replayed
alone and does not depend on N. The environment acts at the controller's decision step
(``decision_steps`` of contract 1: 1 for MOBIL+IDM, the training value for a policy);
metrics are computed per physics step from the recorded table (metrics.py), the same
code for every controller.

Output directory (written to a temporary directory beside it, then renamed, so an
error leaves nothing behind):

- ``summary.json``: per metric over the N perturbed episodes mean, std (ddof 1), min,
  max, a 95% confidence interval of the mean (Student t) and the count of defined
  values; the unperturbed episode's metrics; counts of collisions, boundary exits and
  episodes that reached the end of the section. NaN (undefined) is written as null.
- ``episodes.csv``: one row per episode (0 = unperturbed): seed, perturbed, every metric,
  the lane-change times.
- ``trajectory.csv``: the unperturbed episode's tidy table (record.py).
- ``config.toml``: the exact configuration the episodes ran under.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hybridlane.config import Config, load_config, to_toml, with_overrides
from hybridlane.experiments import UsageError
from hybridlane.experiments.metrics import METRIC_NAMES, episode_metrics, lane_changes
from hybridlane.experiments.record import EpisodeTable, record_batch, record_episode, supports_batch, write_csv_rows

HELP = "evaluate MOBIL+IDM, the scripted pass or a trained policy on a scenario: unperturbed + N perturbed episodes"
SCRIPTED_PASS = "scripted-pass"
BUILTIN_CONTROLLERS = ("mobil-idm", SCRIPTED_PASS)
SCENARIOS = (1, 2, 3, 4)
FLAG_COUNTS = {"collisions": "collision", "boundary_exits": "boundary_exit", "end_of_section": "end_of_section"}


@dataclass
class EvaluationResult:
    """What ``evaluate`` measured. ``tables[0]`` is the unperturbed episode."""

    summary: dict[str, Any]
    per_episode: list[dict[str, Any]]
    tables: list[EpisodeTable]
    config: Config
    extras: dict[str, Any] = field(default_factory=dict)


# -- controllers ---------------------------------------------------------------------------------
def make_controller(spec: str, scenario: int, config: Config):
    """``mobil-idm`` (the Sec. 4.2 baseline, built for ``config``), ``scripted-pass`` (the scripted
    patient pass of baselines/scripted_pass.py, scenarios 1, 2 and 4), or any spec
    ``hybridlane.agents.load_policy`` takes (run directory, checkpoint, ``pretrained:sN``).
    A run directory with refine stages gives its final policy (``final_policy``)."""
    if spec == "mobil-idm":
        from hybridlane.baselines import MobilIdmController

        return MobilIdmController(config)
    if spec == SCRIPTED_PASS:
        from hybridlane.baselines import ScriptedPassController, unsupported_scenario

        if (why := unsupported_scenario(scenario)) is not None:
            raise UsageError(why)
        return ScriptedPassController(config)
    return _load_policy(final_policy(spec))


def final_policy(spec: str) -> str:
    """The run's final policy for a run directory whose config (``config.toml``) has refine stages: the
    last stage's directory (``train.final_run_dir``) once that stage holds a policy. Anything else, and a
    run whose stages have not started, is returned as given; ``RUN/policy.msgpack`` names the first
    stage's policy itself."""
    path = Path(spec)
    if not (path.is_dir() and (path / "config.toml").is_file()):
        return spec
    from hybridlane.agents.checkpoint import POLICY_NAME
    from hybridlane.config import ConfigError, load_config
    from hybridlane.experiments.refine import final_run_dir

    try:
        final = final_run_dir(load_config(path / "config.toml"), path)
    except ConfigError:  # load_policy reads the run's own policy, and says what is wrong with it
        return spec
    return str(final) if final != path and (final / POLICY_NAME).is_file() else spec


def _load_policy(spec: str):
    try:
        from hybridlane.agents import load_policy
    except ImportError as err:
        raise UsageError(f"cannot load policy {spec!r}: hybridlane.agents.load_policy is not available ({err})") from None
    return load_policy(spec)


def controller_name(controller) -> str:
    return str(getattr(controller, "name", type(controller).__name__))


# -- seeds and evaluation ------------------------------------------------------------------------
def episode_seeds(seed: int, episodes: int) -> list[int]:
    """Reset seeds: ``seed`` for the unperturbed episode 0, then one derived seed per perturbed episode."""
    if seed < 0:
        raise UsageError(f"--seed must be a non-negative integer, got {seed}")
    derived = [int(np.random.SeedSequence([seed, i]).generate_state(1)[0]) for i in range(1, episodes + 1)]
    return [seed] + derived


def trained_config(controller, fallback: Config) -> Config:
    """The configuration a trained policy was trained with (``controller.config``), else ``fallback``."""
    own = getattr(controller, "config", None)
    return own if isinstance(own, Config) else fallback


def reference_config(config: Config) -> Config:
    """The configuration MOBIL+IDM runs under wherever a policy is compared with it (criterion 6, Table 4,
    the training checks and exams): ``config`` without the safety filter (``dynamics.shield_inverse_ttc``),
    which Sec. 4.2's baseline does not have. ``hybridlane evaluate --controller mobil-idm`` alone takes
    the configuration it is given."""
    if config.dynamics.shield_inverse_ttc == 0:
        return config
    return with_overrides(config, ["dynamics.shield_inverse_ttc=0"])


def evaluation_config(controller, config: Config) -> Config:
    """``config`` with the controller's decision step (contract 1), if it names one."""
    steps = getattr(controller, "decision_steps", None)
    if steps is not None and steps != config.dynamics.decision_steps:
        config = with_overrides(config, [f"dynamics.decision_steps={int(steps)}"])
    return config


def evaluate(controller, scenario: int, episodes: int, seed: int, config: Config, progress: bool = True,
             batched: bool | None = None, keep_tables: bool = False, name: str | None = None) -> EvaluationResult:
    """Run the unperturbed episode and ``episodes`` perturbed ones and measure them.

    A controller with ``act_batch``/``reset_batch`` runs all episodes at once on the
    simulation core (``record_batch``; identical tables, much faster), others run
    episode by episode through ``LaneChangeEnv`` (``batched=False`` forces that).
    ``keep_tables`` keeps every episode's table (else only the unperturbed one).
    ``name`` labels the controller in the summary (default: its ``name`` attribute or class).
    """
    if scenario not in SCENARIOS:
        raise UsageError(f"unknown scenario {scenario!r}: choose 1, 2, 3 or 4")
    if not isinstance(episodes, (int, np.integer)) or episodes < 1:
        raise UsageError(f"episodes must be a positive integer, got {episodes!r}")
    cfg = evaluation_config(controller, config)
    seeds = episode_seeds(seed, int(episodes))
    perturb = [False] + [True] * int(episodes)
    from tqdm import tqdm

    bar = tqdm(total=len(seeds), desc=f"evaluate s{scenario}", unit="ep", file=sys.stderr, disable=not progress,
               leave=False)
    try:
        use_batch = supports_batch(controller) if batched is None else batched
        if use_batch:
            tables = record_batch(cfg, scenario, controller, seeds, perturb, on_done=bar.update)
        else:
            from hybridlane.envs.lane_change import LaneChangeEnv

            env = LaneChangeEnv(scenario, cfg)
            tables = []
            for i, (s, p) in enumerate(zip(seeds, perturb)):
                tables.append(record_episode(env, controller, s, p, episode=i))
                bar.update(1)
    finally:
        bar.close()
    per_episode = []
    for i, (table, s, p) in enumerate(zip(tables, seeds, perturb)):
        row: dict[str, Any] = {"episode": i, "seed": s, "perturbed": p}
        row.update(episode_metrics(table, cfg))
        row["lane_change_times"] = lane_changes(table)
        per_episode.append(row)
    summary = summarise(per_episode, name or controller_name(controller), scenario, int(episodes), seed, cfg)
    return EvaluationResult(summary=summary, per_episode=per_episode,
                            tables=tables if keep_tables else tables[:1], config=cfg)


def summarise(per_episode: list[dict[str, Any]], controller: str, scenario: int, episodes: int, seed: int,
              cfg: Config) -> dict[str, Any]:
    """Statistics over the perturbed episodes, the unperturbed episode's values, and event counts."""
    from hybridlane import __version__

    perturbed = [row for row in per_episode if row["perturbed"]]
    unperturbed = next((row for row in per_episode if not row["perturbed"]), None)
    stats = {name: describe([row[name] for row in perturbed]) for name in METRIC_NAMES}
    counts = {key: int(sum(row[name] > 0 for row in perturbed)) for key, name in FLAG_COUNTS.items()}
    return {
        "controller": controller,
        "scenario": scenario,
        "episodes": episodes,
        "seed": seed,
        "decision_steps": cfg.dynamics.decision_steps,
        "dt": cfg.dynamics.dt,
        "hybridlane_version": __version__,
        "metrics": stats,
        "counts": counts,
        "unperturbed": None if unperturbed is None else {name: unperturbed[name] for name in METRIC_NAMES}
        | {"lane_change_times": unperturbed["lane_change_times"]},
    }


def describe(values: list[float]) -> dict[str, float]:
    """mean, std (ddof 1), min, max and the Student-t 95% interval of the mean, over the defined values."""
    x = np.asarray(values, float)
    x = x[np.isfinite(x)]
    n = x.size
    nan = float("nan")
    if n == 0:
        return {"mean": nan, "std": nan, "min": nan, "max": nan, "ci95_low": nan, "ci95_high": nan, "n": 0}
    mean = float(x.mean())
    std = float(x.std(ddof=1)) if n > 1 else nan
    if n > 1:
        half = student_t_quantile(0.95, n - 1) * std / math.sqrt(n)
        low, high = mean - half, mean + half
    else:
        low = high = nan
    return {"mean": mean, "std": std, "min": float(x.min()), "max": float(x.max()),
            "ci95_low": low, "ci95_high": high, "n": int(n)}


def _t_central_probability(t: float, df: int) -> float:
    """P(|T| <= t) for Student's t with integer ``df`` (Abramowitz & Stegun 26.7.3-4, exact)."""
    theta = math.atan(t / math.sqrt(df))
    c2, s = math.cos(theta) ** 2, math.sin(theta)
    if df % 2:  # odd: (2/pi) [theta + sin cos (1 + 2/3 cos^2 + 2*4/(3*5) cos^4 + ...)]
        term, total = 1.0, 1.0 if df > 1 else 0.0
        for j in range(1, (df - 1) // 2):
            term *= (2.0 * j) / (2.0 * j + 1.0) * c2
            total += term
        return 2.0 / math.pi * (theta + s * math.cos(theta) * total)
    term, total = 1.0, 1.0  # even: sin (1 + 1/2 cos^2 + 1*3/(2*4) cos^4 + ...)
    for j in range(1, df // 2):
        term *= (2.0 * j - 1.0) / (2.0 * j) * c2
        total += term
    return s * total


def student_t_quantile(confidence: float, df: int) -> float:
    """t such that P(|T| <= t) = ``confidence`` (two-sided), by bisection on the exact CDF.

    Used for the confidence intervals without importing scipy.stats (about 1 s of import).
    """
    if df < 1:
        raise ValueError("df must be at least 1")
    if df > 2000:  # the normal quantile with the first Cornish-Fisher terms, error < 1e-9
        z = _normal_quantile(0.5 + confidence / 2.0)
        return z + (z**3 + z) / (4.0 * df) + (5 * z**5 + 16 * z**3 + 3 * z) / (96.0 * df**2)
    low, high = 0.0, 1.0
    while _t_central_probability(high, df) < confidence:
        high *= 2.0
    for _ in range(100):
        mid = 0.5 * (low + high)
        if _t_central_probability(mid, df) < confidence:
            low = mid
        else:
            high = mid
        if high - low < 1e-12 * high:
            break
    return 0.5 * (low + high)


def _normal_quantile(p: float) -> float:
    low, high = -40.0, 40.0
    for _ in range(200):
        mid = 0.5 * (low + high)
        if 0.5 * math.erfc(-mid / math.sqrt(2.0)) < p:
            low = mid
        else:
            high = mid
    return 0.5 * (low + high)


# -- writing -------------------------------------------------------------------------------------
def check_output_dir(out: str | Path, overwrite: bool = False) -> Path:
    """Fail early (UsageError, one line) if ``out`` cannot be created or would clobber something."""
    out = Path(out)
    if out.exists():
        if not out.is_dir():
            raise UsageError(f"cannot write to {out}: it exists and is not a directory")
        if any(out.iterdir()) and not overwrite:
            raise UsageError(f"{out} already exists and is not empty (choose another --out, or --overwrite)")
    ancestor = out.parent
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise UsageError(f"cannot write to {out}: {ancestor} is not a directory")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise UsageError(f"cannot write to {out}: {ancestor} is not writable")
    return out


def write_evaluation(result: EvaluationResult, out_dir: str | Path, overwrite: bool = False) -> Path:
    """Write summary.json, episodes.csv, trajectory.csv and config.toml into ``out_dir`` atomically."""
    out = check_output_dir(out_dir, overwrite)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    except OSError as err:
        raise UsageError(f"cannot write to {out}: {err.strerror or err}") from None
    try:
        with (tmp / "summary.json").open("w") as fh:
            json.dump(_json_safe(result.summary), fh, indent=2, allow_nan=False)
            fh.write("\n")
        rows = [{**row, "lane_change_times": " ".join(f"{t:.10g}" for t in row["lane_change_times"])}
                for row in result.per_episode]
        write_csv_rows(tmp / "episodes.csv", rows)
        result.tables[0].to_csv(tmp / "trajectory.csv")
        (tmp / "config.toml").write_text(to_toml(result.config))
        os.chmod(tmp, 0o777 & ~_umask())
        if out.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".old", dir=out.parent))
            os.rename(out, old / "previous")
            os.rename(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.rename(tmp, out)
    except BaseException as err:
        shutil.rmtree(tmp, ignore_errors=True)
        if isinstance(err, OSError):
            raise UsageError(f"cannot write to {out}: {err.strerror or err}") from None
        raise
    return out


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _json_safe(value: Any) -> Any:
    """NaN/inf -> None, NumPy scalars -> Python, recursively."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    return value


# -- command line --------------------------------------------------------------------------------
def add_arguments(parser) -> None:
    parser.add_argument("--controller", metavar="NAME", help="a built-in controller: mobil-idm (Sec. 4.2) or "
                        "scripted-pass (ours: a scripted patient pass, scenarios 1, 2 and 4)")
    parser.add_argument("--policy", metavar="SPEC", help="a trained policy: run directory, checkpoint, pretrained:sN or pretrained:sN-paper")
    parser.add_argument("--scenario", metavar="N", help="1-4 (Table 3); a policy's own scenario by default")
    parser.add_argument("--episodes", metavar="N", default="100", help="perturbed episodes (default 100)")
    parser.add_argument("--seed", metavar="S", default="0", help="seed of the episodes' starts (default 0)")
    parser.add_argument("--out", metavar="DIR", help="output directory (summary.json, episodes.csv, trajectory.csv)")
    parser.add_argument("--preset", metavar="P", help="config preset: default or paper (a policy's own config otherwise)")
    parser.add_argument("--config", metavar="FILE", help="a TOML config file")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="a.b=v",
                        help="override a config value (repeatable)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing, non-empty --out")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _int(name: str, text: Any) -> int:
    try:
        return int(str(text))
    except ValueError:
        raise UsageError(f"{name} must be an integer, got {text!r}") from None


def run(args) -> int:
    if (args.controller is None) == (args.policy is None):
        raise UsageError("give exactly one of --controller NAME or --policy SPEC")
    if args.controller is not None and args.controller not in BUILTIN_CONTROLLERS:
        raise UsageError(f"unknown controller {args.controller!r} (built in: {', '.join(BUILTIN_CONTROLLERS)}; "
                         "use --policy SPEC for a trained one)")
    if args.out is None:
        raise UsageError("--out DIR is required")
    episodes = _int("--episodes", args.episodes)
    if episodes < 1:
        raise UsageError(f"--episodes must be at least 1, got {episodes}")
    seed = _int("--seed", args.seed)
    if seed < 0:
        raise UsageError(f"--seed must be a non-negative integer, got {seed}")
    scenario = None if args.scenario is None else _int("--scenario", args.scenario)
    if scenario is not None and scenario not in SCENARIOS:
        raise UsageError(f"unknown scenario {scenario}: choose 1, 2, 3 or 4")
    out = check_output_dir(args.out, args.overwrite)

    user_config = args.config is not None or args.preset is not None
    cfg = load_config(args.config, args.preset)
    if args.policy is not None:
        final = final_policy(args.policy)
        if final != args.policy:
            print(f"{args.policy} has refine stages: evaluating its final one, {final} "
                  f"({Path(args.policy) / 'policy.msgpack'} is the first stage's)", file=sys.stderr)
        controller = make_controller(final, scenario or 0, cfg)
        if not user_config:
            cfg = trained_config(controller, cfg)  # evaluate under the configuration it was trained with
        if scenario is None:
            scenario = getattr(controller, "scenario", None)
    cfg = with_overrides(cfg, args.overrides)
    if scenario is None:
        raise UsageError("--scenario N is required")
    if args.controller is not None:
        controller = make_controller(args.controller, scenario, cfg)
    label = args.controller or getattr(controller, "name", None) or f"policy:{args.policy}"
    result = evaluate(controller, scenario, episodes, seed, cfg, progress=not args.no_progress, name=label)
    path = write_evaluation(result, out, overwrite=args.overwrite)
    print(format_summary(result.summary))
    print(f"wrote {path}/summary.json, episodes.csv, trajectory.csv")
    return 0


def format_summary(summary: dict[str, Any]) -> str:
    """A few lines for the terminal: the paper's two metrics and the safety counts."""
    m, c = summary["metrics"], summary["counts"]
    lines = [f"{summary['controller']} scenario {summary['scenario']}: {summary['episodes']} perturbed episodes "
             f"(seed {summary['seed']}, decision every {summary['decision_steps']} step(s))"]
    for name in ("comfort", "max_inverse_ttc", "lane_changes", "mean_speed"):
        s = m[name]
        lines.append(f"  {name:16s} mean {s['mean']:.4g}  95% CI [{s['ci95_low']:.4g}, {s['ci95_high']:.4g}]  "
                     f"min {s['min']:.4g}  max {s['max']:.4g}")
    u = summary["unperturbed"]
    lines.append(f"  unperturbed: comfort {u['comfort']:.4g}, max inverse TTC {u['max_inverse_ttc']:.4g}, "
                 f"lane changes: {', '.join(f'{t:.1f} s' for t in u['lane_change_times']) or 'none'}")
    lines.append(f"  collisions {c['collisions']}, boundary exits {c['boundary_exits']}, "
                 f"reached the end {c['end_of_section']} of {summary['episodes']}")
    return "\n".join(lines)
