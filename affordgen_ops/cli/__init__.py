"""The ``affordgen`` command line: one sub-module per command group, registered below.

Each sub-module exposes ``register(subparsers)``, adding its parser with ``set_defaults(func=...)``;
``func(args) -> int`` returns the exit code. ``AffordGenError`` becomes one line on stderr.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from affordgen_ops.errors import AffordGenError

#: Command modules, in the order they appear in ``affordgen --help``. A missing one is skipped so
#: that stages can land one at a time.
COMMAND_MODULES = (
    "affordgen_ops.cli.meshes_cmd",
    "affordgen_ops.cli.canonicalize_cmd",
    "affordgen_ops.cli.correspond_cmd",
    "affordgen_ops.cli.demo_cmd",
    "affordgen_ops.cli.generate_cmd",
    "pipelines.commands",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="affordgen", description="AffordGen: demonstrations on new meshes.")
    subparsers = parser.add_subparsers(dest="command", required=True)
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:
                continue
            raise
        module.register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except AffordGenError as exc:
        print(f"affordgen: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("affordgen: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
