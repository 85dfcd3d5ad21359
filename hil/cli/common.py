"""Helpers shared by the subcommands."""

from __future__ import annotations

import argparse
from pathlib import Path

import can_dbc


def add_dbc_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dbc", metavar="FILE", type=Path, default=None,
                        help=f"CAN matrix to use (default: the shipped {can_dbc.DBC_PATH.name})")


