"""What a real-time node asks of its host: the scheduling policy and the collector's timing."""

import gc
import os

from hil.running.realtime import host


def test_fifo_where_permitted_else_normal_with_the_reason(monkeypatch):
    calls = []
    monkeypatch.setattr(os, "sched_setscheduler", lambda pid, policy, param: calls.append(
        (policy, param.sched_priority)))
    assert host.use_scheduling("fifo", 10) == ("SCHED_FIFO 10", None)
    assert calls == [(os.SCHED_FIFO, 10)]

    def refuse(pid, policy, param):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    policy, why = host.use_scheduling("fifo", 10)
    assert policy == "SCHED_OTHER" and "not permitted" in why and "RLIMIT_RTPRIO of at least 10" in why
    assert host.use_scheduling("normal") == ("SCHED_OTHER", None)  # never asks


def test_priorities_are_rate_monotonic():
    control = 0.002
    assert host.rate_monotonic_priority(0.002, control) == host.RT_PRIORITY
    assert host.rate_monotonic_priority(0.1, control) == host.RT_PRIORITY - 1  # the HMI


def test_collector_runs_only_in_enough_slack():
    c = host.Collector(budget_s=0.001)
    c.start()
    try:
        assert not gc.isenabled()
        junk = [[] for _ in range(2 * host.GEN0_THRESHOLD)]  # containers to look at
        c.in_slack(0.0005)  # not enough time before the next release
        assert c.collections == 0
        c.in_slack(0.0015)
        assert c.collections == 1 and gc.get_count()[0] < host.GEN0_THRESHOLD
        del junk
    finally:
        c.stop()
        gc.unfreeze()
    assert gc.isenabled()
