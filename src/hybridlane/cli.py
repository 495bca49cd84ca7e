"""The ``hybridlane`` command line: thin; it parses, calls experiments and prints errors.

Each subcommand lives in a module of ``hybridlane.experiments`` that provides
``HELP`` (one line), ``add_arguments(parser)`` and ``run(args) -> int``. Heavy
imports (JAX, matplotlib) happen inside ``run`` so that ``--help`` is instant.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from hybridlane.config import ConfigError
from hybridlane.experiments import UsageError

# subcommand -> module
COMMANDS: dict[str, str] = {
    "evaluate": "hybridlane.experiments.evaluate",
    "train": "hybridlane.experiments.train",
    "reproduce": "hybridlane.experiments.reproduce",
}


def build_parser() -> argparse.ArgumentParser:
    from hybridlane import __version__

    parser = argparse.ArgumentParser(prog="hybridlane", description="Integrated car following and lane changing with P-DQN.")
    parser.add_argument("--version", action="version", version=f"hybridlane {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module_name in COMMANDS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(run=module.run)
    return parser


def run_tool(main, name: str, argv: list[str] | None = None) -> int:
    """A script's ``main(argv)`` (tools/), with a bad policy or config said in one line, as the CLI says it."""
    try:
        return int(main(argv) or 0)
    except (ConfigError, UsageError) as err:
        print(f"{name}: error: {err}", file=sys.stderr)
        return 2


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "run", None) is None:
        parser.print_help()
        return 2
    try:
        return int(args.run(args) or 0)
    except (ConfigError, UsageError) as err:
        print(f"hybridlane {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"hybridlane {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
