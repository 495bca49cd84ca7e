"""Score the policies in a run's ``candidates/`` (``train.exam_episodes``) on criteria 1-5.

    python tools/score_candidates.py RUN --scenario N [--episodes 100] [--seed 1000]

Each candidate runs the unperturbed episode and N perturbed ones from ``--seed`` (as ``hybridlane
evaluate``; 1000 is the evaluation's, so pass another seed to keep the evaluation unseen). Prints one
markdown row per candidate: the episodes passing all of criteria 1-5, criterion 2 and criterion 5,
and the mean C and maximum inverse TTC. docs/research-log.md ("Rare misses") used it on runs that kept
every check's policy passing 10 of 11.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hybridlane.config import preset
from hybridlane.experiments.criteria import EPISODE_CRITERIA, result_checks
from hybridlane.experiments.evaluate import evaluate, make_controller


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", type=Path, help="a run directory with candidates/")
    parser.add_argument("--scenario", type=int, required=True, choices=(1, 2, 3, 4))
    parser.add_argument("--episodes", type=int, default=100, help="perturbed episodes (default 100)")
    parser.add_argument("--seed", type=int, default=1000, help="seed of the episodes' starts (default 1000)")
    args = parser.parse_args(argv)
    files = sorted((args.run / "candidates").glob("*.msgpack"))
    if not files:
        parser.error(f"{args.run}: no candidates/*.msgpack (train with train.exam_episodes > 0)")
    print("| candidate | criteria 1-5 | 2. lanes, centred | 5. time gap | C | max inverse TTC |\n|---|---|---|---|---|---|")
    for path in files:
        policy = make_controller(str(path), args.scenario, preset("default"))
        result = evaluate(policy, args.scenario, args.episodes, args.seed, policy.config, progress=False,
                          keep_tables=True, name=path.name)
        checks = result_checks(result, args.scenario, policy.config)
        n = len(checks)
        passed = sum(all(c[k] is not False for k in EPISODE_CRITERIA) for c in checks)
        lanes, gap = (sum(c[k] is not False for c in checks) for k in ("lanes", "time_gap"))
        m = result.summary["metrics"]
        print(f"| {path.stem} | {passed}/{n} | {lanes}/{n} | {gap}/{n} | {m['comfort']['mean']:.3f} | "
              f"{m['max_inverse_ttc']['mean']:.3f} |", flush=True)
    return 0


if __name__ == "__main__":
    from hybridlane.cli import run_tool

    sys.exit(run_tool(main, "score_candidates.py"))
