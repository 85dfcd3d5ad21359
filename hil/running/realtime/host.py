"""What a real-time node asks of its host: a scheduling policy, and no collector pauses.

- ``SCHED_FIFO`` where the user may have it (root, CAP_SYS_NICE, or an RLIMIT_RTPRIO of at
  least the priority): a node then preempts every normal process, a CPU hog included, the
  moment its period is released. Otherwise the node stays on the normal policy and says so.
  Nodes sleep between periods and their ticks take well under a period, so they cannot starve
  the machine (and the kernel keeps 5 % of each second for normal processes anyway).
  Priorities are rate-monotonic: the boards at the control rate get ``RT_PRIORITY``, a slower
  one (the HMI, 10 Hz) one less, so its long tick (it drains 100 ms of bus traffic at once)
  never holds off a control-loop board.
- The cyclic garbage collector is switched off inside the loop: everything built at start-up is
  frozen out of its reach (``gc.freeze``), so a collection only walks what the loop made since,
  and it runs in the slack after a tick, when the next release is far enough away.
"""

from __future__ import annotations

import argparse
import gc
import os
import resource

RT_PRIORITY = 10  # SCHED_FIFO priority of the control-rate boards (1..99; kernel threads use 50+)
# A program of the user's on the same host (run --external): below every emulated board (the HMI
# is RT_PRIORITY - 1), so it preempts every normal process yet can never hold a board off.
GUEST_PRIORITY = RT_PRIORITY - 2
POLICY_NORMAL = "SCHED_OTHER"
GEN0_THRESHOLD = gc.get_threshold()[0]  # CPython's own trigger (700 container allocations)
SCHEDULING_CHOICES = ("fifo", "normal")


def rate_monotonic_priority(period_s: float, control_period_s: float) -> int:
    """Shorter period, higher priority (the textbook order for fixed-priority scheduling)."""
    return RT_PRIORITY if period_s <= control_period_s * (1 + 1e-9) else RT_PRIORITY - 1


def add_scheduling_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scheduling", choices=SCHEDULING_CHOICES, default="fifo",
                        help="the board processes' scheduling policy: fifo = SCHED_FIFO where "
                             "permitted (root, CAP_SYS_NICE or RLIMIT_RTPRIO), else normal "
                             "with a note; normal = never ask (default: fifo)")


def use_scheduling(choice: str, priority: int = RT_PRIORITY) -> tuple[str, str | None]:
    """(policy in use, why SCHED_FIFO is not in use, or None)."""
    if choice == "normal":
        return POLICY_NORMAL, None
    return use_realtime_scheduling(priority)


def use_realtime_scheduling(priority: int = RT_PRIORITY) -> tuple[str, str | None]:
    """(policy in use, why SCHED_FIFO could not be had or None)."""
    if not hasattr(os, "sched_setscheduler"):
        return POLICY_NORMAL, "this platform has no sched_setscheduler"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError:
        soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
        return POLICY_NORMAL, (f"SCHED_FIFO not permitted (needs CAP_SYS_NICE, which root "
                               f"normally has, or an RLIMIT_RTPRIO of at least {priority}; it is {soft})")
    except OSError as exc:
        return POLICY_NORMAL, f"SCHED_FIFO refused ({exc.strerror or exc})"
    return f"SCHED_FIFO {priority}", None


def use_normal_scheduling() -> None:
    """Back to SCHED_OTHER once the loop is over: a node that writes its report and exits
    must not hold off the nodes still running at the same real-time priority."""
    if hasattr(os, "sched_setscheduler"):
        try:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass


class Collector:
    """The cyclic GC, run by the loop instead of by allocation counts."""

    def __init__(self, budget_s: float):
        self.budget_s = budget_s  # collect only when at least this much time is left
        self.collections = 0

    def start(self) -> None:
        gc.collect()
        gc.freeze()  # start-up objects (numpy, scipy, cantools...) live for the whole run
        gc.disable()

    def in_slack(self, time_left_s: float) -> None:
        """After a tick: collect when there is garbage to look at and time to do it."""
        if gc.get_count()[0] >= GEN0_THRESHOLD and time_left_s >= self.budget_s:
            gc.collect()
            self.collections += 1

    def stop(self) -> None:
        gc.enable()
