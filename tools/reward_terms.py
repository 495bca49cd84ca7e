"""Each reward term's weighted sum per episode, for several controllers on the same starts.

    python tools/reward_terms.py --scenario N CONTROLLER... [--set a.b=v ...] [--episodes 20] [--seed 1000]

CONTROLLER is anything ``hybridlane evaluate --policy`` takes, or ``mobil-idm``. Every controller runs
under one reward: the ``default`` preset with the ``--set`` overrides (a policy's own config is not
used, so that the sums compare). Prints, per controller, the mean over the perturbed episodes of each
term times its weight (raw units, as ``info["reward_terms"]``) and of the return. docs/research-log.md ("The
edges of Eq. 30 and R4's hurry") used it: R4 charges MOBIL+IDM's patient crossing far more than the
agent's hurried one.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from hybridlane.config import preset, with_overrides
from hybridlane.experiments.evaluate import evaluate, make_controller
from hybridlane.sim.rewards import TERM_NAMES, weight_vector


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("controllers", nargs="+", metavar="CONTROLLER")
    parser.add_argument("--scenario", type=int, required=True, choices=(1, 2, 3, 4))
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="a.b=v")
    parser.add_argument("--episodes", type=int, default=20, help="perturbed episodes (default 20)")
    parser.add_argument("--seed", type=int, default=1000, help="seed of the episodes' starts (default 1000)")
    args = parser.parse_args(argv)
    if args.episodes < 1 or args.seed < 0:
        parser.error("--episodes must be at least 1 and --seed non-negative")
    cfg = with_overrides(preset("default"), args.overrides)
    weights = weight_vector(cfg)
    print("| controller | " + " | ".join(TERM_NAMES) + " | return |")
    print("|---|" + "---|" * (len(TERM_NAMES) + 1))
    for spec in args.controllers:
        result = evaluate(make_controller(spec, args.scenario, cfg), args.scenario, args.episodes, args.seed, cfg,
                          progress=False, keep_tables=True)
        sums = np.mean([[w * np.nansum(table.pivot(f"reward_{name}")[1:, 0]) for name, w in zip(TERM_NAMES, weights)]
                        for table in result.tables[1:]], axis=0)
        ret = np.mean([row["return"] for row in result.per_episode[1:]])
        print(f"| {spec} | " + " | ".join(f"{v:.0f}" for v in sums) + f" | {ret:.0f} |")
    return 0


if __name__ == "__main__":
    from hybridlane.cli import run_tool

    sys.exit(run_tool(main, "reward_terms.py"))
