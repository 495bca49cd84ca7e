"""Copy a finished training run's policy into the package as ``pretrained:sN`` (or ``sN-paper``).

    python tools/ship_pretrained.py RUN_DIR [--preset paper] [--note TEXT] [--config FILE] [--set a.b=v ...]

RUN_DIR may be a refine stage (``RUN/refine-<stage>``): its policy is shipped, and the run's
own config (with ``--set`` overrides, e.g. the ``refine.*`` fields that made the stages) and
episodes make the command, which trains the run and its stages again (``train_and_refine``).
``--config FILE`` records that file's config instead of the run's (the recipe the run was trained with:
a run's own config.toml also names paths the chain set, such as its curriculum source's directory).

Writes ``src/hybridlane/pretrained/s{N}.msgpack`` (``s{N}-paper.msgpack`` with ``--preset paper``: the run's
policy.msgpack, networks and the exact config, no pickle) and records in ``src/hybridlane/pretrained/MANIFEST.json`` the run's
scenario, algorithm, seed, episodes, package version, git commit and the command that
reproduces it.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGET = ROOT / "src" / "hybridlane" / "pretrained"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--preset", default="default", choices=("default", "paper"),
                        help="the preset the run trained (default: default; paper ships it as pretrained:sN-paper)")
    parser.add_argument("--note", default="", help="what is known about this policy (evaluation, caveats)")
    parser.add_argument("--config", type=Path, help="record this config file (the run's recipe) instead of its config.toml")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="a.b=v",
                        help="an override of the run's config to record (repeatable)")
    args = parser.parse_args()
    stage = args.run_dir.name[len("refine-"):] if args.run_dir.name.startswith("refine-") else None
    base = args.run_dir.parent if stage else args.run_dir
    run = json.loads((base / "run.json").read_text())
    scenario = int(run["scenario"])
    from hybridlane.config import load_config, to_toml, with_overrides
    from hybridlane.experiments.reproduce import shipped_name

    name = shipped_name(scenario, args.preset)
    TARGET.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(args.run_dir / "policy.msgpack", TARGET / f"{name}.msgpack")
    cfg = with_overrides(load_config(args.config or base / "config.toml"), args.overrides)
    (TARGET / f"{name}.toml").write_text(to_toml(cfg))
    if stage:
        run = {**run, "refine_stage": stage}
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT).stdout.strip()
    manifest_path = TARGET / "MANIFEST.json"
    manifest = json.loads(manifest_path.read_text()) if manifest_path.exists() else {}
    manifest[name] = {
        **run,
        **({"preset": args.preset} if args.preset != "default" else {}),
        "command": (f"hybridlane train --scenario {scenario} --algo {run['algo']} --seed {run['seed']} "
                    f"--episodes {run['episodes']} --config src/hybridlane/pretrained/{name}.toml --out runs/{name}"),
        "shipped_at_commit": commit,
        "note": args.note,
    }
    manifest_path.write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    print(f"shipped {args.run_dir} as pretrained:{name}")


if __name__ == "__main__":
    main()
