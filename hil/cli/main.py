"""Entry point of ``escooter-sil``: dispatches to one module per subcommand.

Each subcommand module has ``NAME``, ``HELP``, ``add_arguments(parser)`` and ``main(args) -> int``.
Errors the user can fix (``EscooterError``) print one line and exit with status 2.
"""

from __future__ import annotations

import argparse
import importlib
import shlex
import signal
import sys

from hil import __version__
from hil.errors import EscooterError, Terminated

SUBCOMMANDS = ("run", "campaign", "dbc", "node", "dump", "replay", "diag", "plot", "bench", "watch")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="escooter-sil",
        description="Software-in-the-loop emulator of a self-balancing two-wheel e-scooter "
                    "whose boards talk over CAN.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMANDS:
        module = importlib.import_module(f"hil.cli.{name}")
        p = sub.add_parser(name, help=module.HELP, description=module.__doc__,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(p)
        p.set_defaults(_main=module.main)
    return parser


def _terminate(signum, frame) -> None:
    """SIGTERM stops a command as Ctrl-C does (its own exit status, 143); once only, so the
    clean-up that follows is not interrupted again."""
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise Terminated()


def _spare_asammdf(argv: list[str]) -> None:
    """python-can imports asammdf, where it is installed (the [mf4] extra), at ``import can``:
    0.4-0.6 s for every process, every board process of a run included (a board restarted by a
    kill fault pays it again). A command line that names no .mf4 file runs as if asammdf were
    not installed: None in sys.modules fails its import, and python-can leaves MF4 out."""
    if not any(".mf4" in arg.lower() for arg in argv):
        # typeshed allows modules only; None is the documented way to make an import fail.
        sys.modules.setdefault("asammdf", None)  # type: ignore[arg-type]


def main(argv: list[str] | None = None) -> int:
    _spare_asammdf(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    # What a run's folder says made it (hil.evidence.run_folder's marker).
    args.command_line = shlex.join(["escooter-sil", *(sys.argv[1:] if argv is None else argv)])
    if not getattr(args, "_main", None):
        parser.print_help()
        return 2
    if args.command != "node":  # a node handles its signals itself (a clean stop of its loop)
        signal.signal(signal.SIGTERM, _terminate)
        # A script's background job inherits SIGINT ignored: Ctrl-C's clean stop (kill -INT)
        # must work there as well.
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return int(args._main(args) or 0)
    except EscooterError as exc:
        print(f"escooter-sil {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except Terminated:
        print(f"escooter-sil {args.command}: terminated (SIGTERM)", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print(f"escooter-sil {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
