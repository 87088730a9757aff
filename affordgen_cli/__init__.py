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

#: Command name -> module, in the order they appear in ``affordgen --help``. Only the module of the
#: command being run is imported (some pull in torch or the simulator).
COMMAND_MODULES = {
    "meshes": "affordgen_cli.meshes_cmd",
    "canonicalize": "affordgen_cli.canonicalize_cmd",
    "correspond": "affordgen_cli.correspond_cmd",
    "demo": "affordgen_cli.demo_cmd",
    "generate": "affordgen_cli.generate_cmd",
    "episodes": "affordgen_cli.episodes_cmd",
    "dataset": "affordgen_cli.dataset_cmd",
    "policy": "affordgen_cli.policy_cmd",
    "protocol": "affordgen_cli.protocol_cmd",
    "pipeline": "affordgen_cli.pipeline_cmd",
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser with ``command``'s sub-parser only, or with every command's when ``command`` is None."""
    parser = argparse.ArgumentParser(prog="affordgen", description="AffordGen: demonstrations on new meshes.")
    subparsers = parser.add_subparsers(dest="command", required=True)
    for name, module_name in COMMAND_MODULES.items():
        if command is not None and name != command:
            continue
        importlib.import_module(module_name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = argv[0] if argv and argv[0] in COMMAND_MODULES else None
    args = build_parser(command).parse_args(argv)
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
