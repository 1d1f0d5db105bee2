"""`nbv bench mapping|plan|delivery|idle`: speed, agreement and CPU figures, each against
its reference.
"""
from __future__ import annotations

from nbv_tools.cli import register_modules

BENCH_MODULES = ('nbv_tools.bench_mapping', 'nbv_tools.bench_plan', 'nbv_tools.bench_delivery',
                 'nbv_tools.bench_idle')


def register(subparsers) -> None:
    p = subparsers.add_parser('bench', help='benchmarks against the reference implementations',
                              description='Benchmarks that print a table (or --json) of our '
                              'figures beside the reference measured in the same run.')
    sub = p.add_subparsers(dest='bench', metavar='BENCH', required=True)
    register_modules(sub, BENCH_MODULES)
