"""Random search for the scripted patient pass's gains (config.scripted_pass), on perturbed starts.

    python tools/tune_scripted_pass.py                       # scenario 2, about 10 minutes on one core
    python tools/tune_scripted_pass.py --plans 40 --refine 20 --starts 20   # a minute

Each plan (a value for every field of ``BOX``, the rest at their defaults) drives the scenario's
unperturbed start and ``--starts`` perturbed ones (seeds from ``--seed``, 2000: not the
evaluation's 1000) at two widths, the evaluation's perturbation and ``--wide`` times it (the
refine stages' training starts, ``refine.perturb_scale``). It acts every ``--decision-steps``
physics steps, its command held in between, as the training's demonstrations are (5 under
``default``, the 0.5 s decision). A plan's score is, first, whether its mean C and mean max inverse TTC on the
evaluation's width are both below MOBIL+IDM's on the same starts (criterion 6), then how many of
the episodes pass criteria 1-5 (experiments/criteria.py), then the larger of the two ratios. Stage 1 runs the defaults and ``--plans`` - 1 plans
sampled uniformly in the box; stage 2
perturbs the best five (Gaussian, 8% of each range) ``--refine`` times. Prints the ten best and the
best as ``--set scripted_pass.FIELD=VALUE`` lines; the presets' defaults came from this search
(docs/research-log.md, session 29), before session 30 widened ``pass_speed_margin`` (3.5 to 6 m/s) and
added ``follow_speed_max`` and ``follow_feedforward`` for scenario 4's leaders (its best: 8 of 61 starts).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from hybridlane.baselines import MobilIdmController, ScriptedPassController
from hybridlane.config import Config, preset, with_overrides
from hybridlane.experiments import metrics
from hybridlane.experiments.criteria import EPISODE_CRITERIA, episode_checks
from hybridlane.experiments.evaluate import episode_seeds
from hybridlane.experiments.record import record_batch

BOX = {  # field -> (low, high)
    "pass_speed_margin": (1.0, 6.0), "pass_acceleration": (0.2, 1.0), "speed_gain": (0.2, 1.5),
    "pass_distance": (14.5, 20.0), "follow_gain": (0.04, 0.2), "origin_gain": (0.03, 0.12),
    "follow_acceleration": (0.1, 1.0), "creep_gain": (0.0, 0.12),
    "move_distance": (14.5, 20.0),
    "lateral_speed": (0.3, 1.0), "lateral_acceleration": (0.05, 0.3), "jerk": (0.1, 1.5),
    "follow_speed_max": (15.0, 20.0), "follow_feedforward": (0.0, 1.0),  # scenario 4's accelerating leaders
}


def plan_config(cfg: Config, plan: dict[str, float]) -> Config:
    return with_overrides(cfg, [f"scripted_pass.{k}={v!r}" for k, v in plan.items()])


def run_plan(cfg: Config, scenario: int, plan: dict[str, float], starts: list[tuple[Config, list[int], list[bool]]],
             decision_steps: int) -> dict[str, list]:
    """Per width (the entries of ``starts``): the episodes passing criteria 1-5, and C and max inverse TTC
    of each perturbed episode."""
    out: dict[str, list] = {"ok": [], "C": [], "ittc": []}
    for base, seeds, perturb in starts:
        c = plan_config(base, plan)
        ctrl = ScriptedPassController(c)
        ctrl.decision_steps = decision_steps
        ok, comfort, ittc = 0, [], []
        for tb, p in zip(record_batch(c, scenario, ctrl, seeds, perturb), perturb):
            ch = episode_checks(tb, scenario, c)
            ok += all(ch[k] in (True, None) for k in EPISODE_CRITERIA)
            if p:
                comfort.append(metrics.comfort(tb))
                ittc.append(metrics.max_inverse_ttc(tb, c))
        out["ok"].append(ok)
        out["C"].append(float(np.mean(comfort)))
        out["ittc"].append(float(np.mean(ittc)))
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", type=int, default=2, choices=(1, 2, 4))
    parser.add_argument("--plans", type=int, default=300, help="stage 1: uniform plans (default 300)")
    parser.add_argument("--refine", type=int, default=150, help="stage 2: perturbations of the best five (default 150)")
    parser.add_argument("--starts", type=int, default=60, help="perturbed starts per width (default 60)")
    parser.add_argument("--seed", type=int, default=2000, help="seed of the starts (default 2000)")
    parser.add_argument("--wide", type=float, default=2.0, help="the wider starts' perturbation factor (default 2)")
    parser.add_argument("--decision-steps", type=int, default=5, help="physics steps per command (default 5)")
    args = parser.parse_args(argv)
    if min(args.plans, args.starts, args.decision_steps) < 1 or args.refine < 0 or args.wide <= 0:
        parser.error("--plans, --starts and --decision-steps must be at least 1, --refine non-negative, --wide positive")
    cfg = with_overrides(preset("default"), [f"dynamics.decision_steps={args.decision_steps}"])
    t = cfg.traffic
    wide = with_overrides(cfg, [f"traffic.perturb_position={t.perturb_position * args.wide!r}",
                                f"traffic.perturb_speed={t.perturb_speed * args.wide!r}"])
    seeds = episode_seeds(args.seed, args.starts)
    perturb = [False] + [True] * args.starts
    starts = [(cfg, seeds, perturb), (wide, seeds[1:], perturb[1:])]
    n1, n2 = len(seeds), len(seeds) - 1
    ref = with_overrides(preset("default"), ["dynamics.decision_steps=1"])  # MOBIL+IDM as the evaluation runs it
    base = record_batch(ref, args.scenario, MobilIdmController(ref), seeds[1:], perturb[1:])
    c_ref = float(np.mean([metrics.comfort(tb) for tb in base]))
    i_ref = float(np.mean([metrics.max_inverse_ttc(tb, ref) for tb in base]))
    keys = list(BOX)
    lo, hi = np.array([BOX[k][0] for k in keys]), np.array([BOX[k][1] for k in keys])
    rng = np.random.default_rng(0)
    results: list[tuple[dict[str, list], dict[str, float]]] = []
    t0 = time.time()

    def score(r):  # below MOBIL+IDM on both (criterion 6, the evaluation's width), then criteria 1-5, then the margin
        margin = max(r[0]["C"][0] / c_ref, r[0]["ittc"][0] / i_ref)
        return (margin < 1.0, sum(r[0]["ok"]), -margin)

    for j in range(args.plans + args.refine):
        if j == 0:  # the defaults first: the search reports nothing worse
            u = np.array([getattr(cfg.scripted_pass, k) for k in keys])
        elif j < args.plans:
            u = lo + rng.random(len(keys)) * (hi - lo)
        else:
            parents = sorted(results, key=score, reverse=True)[:5]
            u = np.array([parents[j % len(parents)][1][k] for k in keys]) + rng.normal(0, 0.08, len(keys)) * (hi - lo)
        plan = dict(zip(keys, (round(float(v), 4) for v in np.clip(u, lo, hi))))
        results.append((run_plan(cfg, args.scenario, plan, starts, args.decision_steps), plan))
        if (j + 1) % 25 == 0:
            b = max(results, key=score)[0]
            print(f"{j + 1} plans, {time.time() - t0:.0f} s: best {'+'.join(map(str, b['ok']))} of {n1}+{n2} at "
                  f"C {b['C'][0]:.3f}, ITTC {b['ittc'][0]:.3f}", file=sys.stderr, flush=True)
    results.sort(key=score, reverse=True)
    print(f"scenario {args.scenario}: MOBIL+IDM on the {args.starts} perturbed starts: C {c_ref:.3f}, max ITTC {i_ref:.3f}\n")
    print(f"| criteria 1-5, of {n1} + {n2} (wide) | C | max ITTC | C, wide | max ITTC, wide | " + " | ".join(keys) + " |")
    print("|---|---|---|---|---|" + "---|" * len(keys))
    for r, plan in results[:10]:
        print(f"| {r['ok'][0]} + {r['ok'][1]} | {r['C'][0]:.4f} | {r['ittc'][0]:.4f} | {r['C'][1]:.4f} | "
              f"{r['ittc'][1]:.4f} | " + " | ".join(f"{plan[k]:g}" for k in keys) + " |")
    print("\n" + " ".join(f"--set scripted_pass.{k}={v:g}" for k, v in results[0][1].items()))
    return 0


if __name__ == "__main__":
    from hybridlane.cli import run_tool

    sys.exit(run_tool(main, "tune_scripted_pass.py"))
