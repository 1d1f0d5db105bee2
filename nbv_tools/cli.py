"""The `nbv` command: one entry point, a subcommand per job.

Each subcommand lives in its own module exposing ``register(subparsers)``, which adds its
parser and sets ``func`` to a ``run(args) -> int``. The command's name is its module's name
without ``_cmd``, dashes for underscores (``make_scenes`` -> ``make-scenes``). A command line
that names a subcommand imports that module alone, so ``nbv replay`` does not pay for numba,
open3d or the experiment's imports; ``nbv --help`` (or an unknown command) imports them all.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from typing import Sequence

# (module, what it adds), in the order `nbv --help` lists them.
SUBCOMMAND_MODULES = (
    'nbv_tools.launch_cmd',
    'nbv_tools.replay_cmd',
    'nbv_tools.record_cmd',
    'nbv_tools.make_scenes',
    'nbv_tools.reconstruct_cmd',
    'nbv_tools.bench',
    'nbv_tools.experiment_cmd',
    'nbv_tools.view_cmd',
    'nbv_tools.candidates_cmd',
)


def command_name(module: str) -> str:
    """The subcommand a module of :data:`SUBCOMMAND_MODULES` adds."""
    return module.rsplit('.', 1)[-1].removesuffix('_cmd').replace('_', '-')


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The ``nbv`` parser; only the named subcommand's module is imported when ``argv`` names
    one (its first word that is no option), every module otherwise.
    """
    words = [a for a in (sys.argv[1:] if argv is None else argv) if not a.startswith('-')]
    chosen = [m for m in SUBCOMMAND_MODULES if words and command_name(m) == words[0]]
    parser = argparse.ArgumentParser(
        prog='nbv', description='Joint next-best-view planning for a multi-arm depth-camera '
        'cell: run the node graph, replay bags, make scene bags, reconstruct, benchmark and '
        "reproduce the paper's experiments.")
    sub = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)
    register_modules(sub, chosen or SUBCOMMAND_MODULES)
    return parser


def register_modules(subparsers, names) -> None:
    """Let each module of ``names`` add its subcommand (``register(subparsers)``)."""
    for name in names:
        importlib.import_module(name).register(subparsers)


# Options whose value may start with '-' (a list of numbers such as -1,-0.5,0,1,0.5,1), which
# argparse would take for an option: joined to their value before parsing.
SIGNED_LIST_OPTIONS = ('--workspace',)


def join_signed_lists(argv: Sequence[str]) -> list[str]:
    """``['--workspace', '-1,0']`` -> ``['--workspace=-1,0']``; other arguments unchanged."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        if (argv[i] in SIGNED_LIST_OPTIONS and i + 1 < len(argv)
                and argv[i + 1].startswith('-') and ',' in argv[i + 1]):
            out.append(f'{argv[i]}={argv[i + 1]}')
            i += 2
            continue
        out.append(argv[i])
        i += 1
    return out


def main(argv: Sequence[str] | None = None) -> int:
    argv = join_signed_lists(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    sys.exit(main())
