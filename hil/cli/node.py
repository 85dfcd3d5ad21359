"""``escooter-sil node BOARD``: run one board as an OS process in real time (the same board
code as lockstep; ``hil.running.realtime.node`` is its life, this module its command line).

The board's debug port (its state transitions with cause and evidence) is this process's
stderr, which `run` writes to logs/<board>.log. The node runs under SCHED_FIFO where it may
(``hil.running.realtime.host``) and says in one line when it may not. SIGINT/SIGTERM stop a
node cleanly: motor slaves command zero torque first, logs are flushed.

Started by hand, the node runs the scenario and bus its options name. Started by `run`
(``--supervised``), it takes the run's plan from its stdin instead: the scenario, the bus and
the fault rules its orchestrator checked.
"""

from __future__ import annotations

import argparse
import signal
import sys

from hil.cli.common import add_dbc_argument
from hil.cli.run import add_scenario_arguments, load_scenario
from hil.errors import EscooterError
from hil.evidence import run_folder
from hil.faults import kills
from hil.running.boards import BOARD_NAMES, load_dbc
from hil.running.plan import RunPlan
from hil.running.realtime.host import add_scheduling_argument
from hil.running.realtime.link import SupervisorLink
from hil.running.realtime.node import NodeSetup, run_node
from hil.transport.spec import add_bus_arguments, check_for_processes, spec_from_args

NAME = "node"
HELP = "run one board as a real-time process on a CAN bus"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("board", choices=list(BOARD_NAMES), help="which board this process runs")
    add_bus_arguments(p)
    add_scenario_arguments(p)
    p.add_argument("--variant", type=int, default=0,
                   help="index of the [sweep] combination to run (default: 0)")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="folder for the plant's states.csv and this node's report: new, empty, "
                        "or a run's (nodes of one run share it) (default: none, nothing is written)")
    add_dbc_argument(p)
    add_scheduling_argument(p)
    p.add_argument("--supervised", action="store_true", help=argparse.SUPPRESS)
    # Which power-up of the board this process is (hil.faults.kills): 0 starts the run, n > 0
    # is a replacement that waits, imported, until the n-th kill's restart_at_s.
    p.add_argument("--instance", type=int, default=0, help=argparse.SUPPRESS)


def _die_with_parent() -> None:
    """Linux: have the kernel send SIGTERM when the orchestrator dies (polling covers the rest)."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except (OSError, AttributeError):
        pass


def _plan_of(args: argparse.Namespace) -> RunPlan:
    """A node started by hand: the plan its options spell."""
    sc = load_scenario(args)
    variants = sc.variants()
    if not 0 <= args.variant < len(variants):
        raise EscooterError(f"--variant {args.variant}: the scenario has {len(variants)} variant(s)")
    spec = spec_from_args(args)
    check_for_processes(spec, "a node")
    return RunPlan.build(variants[args.variant], load_dbc(args.dbc), args.dbc,
                         scheduling=args.scheduling).on(spec)


def main(args: argparse.Namespace) -> int:
    link = None
    if args.supervised:
        _die_with_parent()
        link = SupervisorLink(sys.stdin)
        plan = link.plan
    else:
        plan = _plan_of(args)
    joins_s, _ = kills.life(plan.faults.outages, args.board, args.instance)
    if args.instance and joins_s is None:
        raise EscooterError(f"--instance {args.instance}: {args.board} does not come back that often")
    out = run_folder.join(args.out, command=args.command_line) if args.out is not None else None
    return run_node(NodeSetup(plan, args.board, out, link, args.instance))
