"""Check a policy against the agent issue's criteria (experiments/criteria.py), beside MOBIL+IDM.

    python tools/criteria.py POLICY --scenario N [--episodes 100] [--seed 1000] [--misses 20] [--set S.F=V]

POLICY is anything ``hybridlane evaluate --policy`` takes (a run directory, a checkpoint,
``pretrained:sN``), or ``scripted-pass`` (the scripted patient pass, baselines/scripted_pass.py). Both controllers run the unperturbed episode and the same N perturbed
ones under the policy's own config (as ``hybridlane evaluate --policy``); prints a markdown
table: per criterion, the episodes that pass, whether it holds, and the numbers; then the episodes that
miss any of criteria 1-5 and how (``--misses N`` rows at most). MOBIL+IDM runs
without a safety filter the policy's config may have (``evaluate.reference_config``).
"""

from __future__ import annotations

import argparse
import sys

from hybridlane.config import preset, with_overrides
from hybridlane.experiments.criteria import check_criteria, details_table, misses_table
from hybridlane.experiments.evaluate import evaluate, make_controller, reference_config, trained_config


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("policy", metavar="POLICY", help="run directory, checkpoint, pretrained:sN or scripted-pass")
    parser.add_argument("--scenario", type=int, required=True, choices=(1, 2, 3, 4))
    parser.add_argument("--episodes", type=int, default=100, help="perturbed episodes (default 100)")
    parser.add_argument("--seed", type=int, default=1000, help="seed of the episodes' starts (default 1000)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.add_argument("--misses", type=int, default=20, help="list at most this many missing episodes (default 20)")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                        help="change the default config scripted-pass drives under (a run keeps its own)")
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.seed < 0 or args.misses < 0:
        parser.error("--episodes must be at least 1, --seed and --misses non-negative")
    base = with_overrides(preset("default"), args.set)
    policy = make_controller(args.policy, args.scenario, base)
    cfg = trained_config(policy, base)
    ref = reference_config(cfg)
    runs = {}
    for name, controller, own in (("policy", policy, cfg), ("mobil-idm", make_controller("mobil-idm", args.scenario, ref), ref)):
        runs[name] = evaluate(controller, args.scenario, args.episodes, args.seed, own, progress=not args.no_progress,
                              keep_tables=True, name=args.policy if name == "policy" else name)
    result = check_criteria(runs["policy"], runs["mobil-idm"], args.scenario, runs["policy"].config)
    print(f"{args.policy}, scenario {args.scenario}: the unperturbed episode and {args.episodes} perturbed "
          f"(seed {args.seed}); criteria {'hold' if result['holds'] else 'do NOT all hold'}\n")
    print(details_table(result))
    print(f"\nEpisodes that miss criteria 1-5 (0 = unperturbed; the evaluation's seeds from {args.seed}):\n")
    print(misses_table(result, limit=args.misses))
    return 0


if __name__ == "__main__":
    from hybridlane.cli import run_tool

    sys.exit(run_tool(main, "criteria.py"))
