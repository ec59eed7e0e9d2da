"""The ``splatrig`` command line.

Each sub-command lives in :mod:`splatrig.commands` as a module with ``HELP`` (one
line), ``add_arguments(parser)`` and ``run(args) -> int``; heavy imports happen
inside ``run`` so ``--help`` stays instant. Bad input ends in one clear line on
stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from .allocator import keep_freed_memory
from .errors import SplatrigError

#: Sub-command name -> module under splatrig.commands, in the order --help lists them.
COMMANDS = ("demo", "info", "rig", "animate", "export", "view", "eval")


def _load(name: str):
    return importlib.import_module(f"splatrig.commands.{name}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="splatrig", description="Rig and animate humanoid Gaussian-splat characters and meshes."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = _load(name)
        except ModuleNotFoundError as e:
            if e.name != f"splatrig.commands.{name}":
                raise
            continue  # a command whose module is not part of this build
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_module=module)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    keep_freed_memory()  # this process is ours: reuse freed tensors' memory (allocator.py)
    try:
        return int(args._module.run(args) or 0)
    except SplatrigError as e:
        print(f"splatrig {args.command}: error: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into `head` and the like: not an error
        sys.stderr.close()
        return 0
    except KeyboardInterrupt:
        print(f"splatrig {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
