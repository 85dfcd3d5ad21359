"""The verdict of a run, and what makes a host stall an overrun rather than a firmware fault.

A run ends in one of five verdicts, each with its exit status (the CLI's last line names it):

===================  ======  ===============================================================
verdict              status  meaning
===================  ======  ===============================================================
stayed up            0       the scenario ran to its end, the scooter did not fall, and
                             bus.log holds every frame the boards sent
fell                 1       the scooter fell: the firmware's doing (no host overrun)
host overrun         3       a board process was not scheduled for longer than a timeout on
                             its frames allows: whatever happened, the firmware cannot be judged
stopped              4       the run did not complete (a board died, the master never
                             balanced); interrupted by SIGINT / SIGTERM it exits 130 / 143
evidence incomplete  5       the scooter stayed up, but bus.log lacks frames a board sent
===================  ======  ===============================================================

(Exit status 2 is bad input, refused before anything ran.) Evidence incomplete only replaces
"stayed up": a fall is the plant's own report, not read from bus.log, so it stands with the
missing frames named beside it; a host overrun or a stopped run already says the firmware
cannot be judged. Every one of them is non-zero, so a script that trusts the exit status never
takes an incomplete record for a clean run.

A board's frames are supervised by receive timeouts (the DBC's SilTimeoutCycles); the
tightest one on any frame a board sends or receives is its limit. A board whose periodic task
did not run for longer than that limit minus one period can make a watchdog expire somewhere
(firmware time advances in whole periods), so such a gap is a host overrun.
"""

from __future__ import annotations

from dataclasses import dataclass

import can_dbc

STAYED_UP, FELL, HOST_OVERRUN, STOPPED = "stayed up", "fell", "host overrun", "stopped"
EVIDENCE_INCOMPLETE = "evidence incomplete"
EXIT_STATUS = {STAYED_UP: 0, FELL: 1, HOST_OVERRUN: 3, STOPPED: 4, EVIDENCE_INCOMPLETE: 5}
EXIT_SIGINT, EXIT_SIGTERM = 130, 143
SEVERITY = (STAYED_UP, EVIDENCE_INCOMPLETE, FELL, HOST_OVERRUN, STOPPED)  # a sweep exits with the worst


@dataclass(frozen=True)
class TimeoutLimit:
    """The tightest receive timeout on the frames one board sends or receives."""

    timeout_s: float
    message: str

    def overrun_gap_s(self, period_s: float) -> float:
        """A scheduling gap longer than this can trip that timeout."""
        return self.timeout_s - period_s


def tightest_timeouts(db, control_rate_hz: float) -> dict[str, TimeoutLimit]:
    """Per DBC node, the tightest timeout among the messages it sends or receives."""
    out: dict[str, TimeoutLimit] = {}
    for msg in db.messages:
        timeout = can_dbc.timeout_s(msg, control_rate_hz)
        if timeout is None:
            continue
        for node in {*msg.senders, *msg.receivers}:
            if node not in out or timeout < out[node].timeout_s:
                out[node] = TimeoutLimit(timeout, msg.name)
    return out


def decide(completed: bool, fell: bool, host_overruns: list, evidence_complete: bool = True) -> str:
    if host_overruns:
        return HOST_OVERRUN
    if not completed:
        return STOPPED
    if fell:
        return FELL
    return STAYED_UP if evidence_complete else EVIDENCE_INCOMPLETE


def worst(verdicts) -> str:
    return max(verdicts, key=SEVERITY.index)


def describe(summary: dict) -> str:
    """The CLI's last line: the verdict, why, and every count of what went wrong meanwhile."""
    verdict = summary.get("verdict", STOPPED)
    text = f"verdict: {verdict}"
    if verdict == HOST_OVERRUN:
        o = summary["host_overruns"][0]
        text += (f": {o['board']} not scheduled for {o['gap_ms']:.0f} ms at {_when(o)}; "
                 f"{o['message']} times out after {o['timeout_ms']:.0f} ms")
        if len(summary["host_overruns"]) > 1:
            text += f" (+{len(summary['host_overruns']) - 1} more)"
        text += "; the firmware cannot be judged"
        joining = overruns_before_joining(summary)
        if joining is not None:
            names, joined_s = joining
            text += (f"; every host overrun came before the external {names}'s first valid frame "
                     f"({joined_s:.2f} s after the start): its start-up held the boards off "
                     "(docs/external-board.md, on one host)")
        if summary.get("completed") is False:  # and the run did not end as planned: say why
            text += f"; stopped: {str(summary.get('stopped_because')).splitlines()[0]}"
    elif verdict == FELL:
        text += f" at t = {summary.get('fall_time_s') or 0:.3f} s"
    elif verdict == STOPPED:  # the first line: a dead board's log tail is printed before
        text += f": {str(summary.get('stopped_because', 'did not complete')).splitlines()[0]}"
    elif verdict == EVIDENCE_INCOMPLETE:
        missed = sum((summary.get("frames_not_recorded") or {}).values())
        text += (f": the scooter stayed up, but bus.log lacks {missed} "
                 f"{_plural('frame{s}', missed)} the boards sent")
        if summary.get("bus_log_error"):
            text += f" ({summary['bus_log_error']})"
    fault = summary.get("master_fault")
    if fault and fault != "NONE":
        text += f"; master {summary.get('master_state', 'FAULT')} {fault}"
    problems = problem_counts(summary)
    if problems:
        text += "; " + ", ".join(problems)
    return text


def overruns_before_joining(summary: dict) -> tuple[str, float] | None:
    """(the external boards, when the last of them sent its first valid frame) when every host
    overrun of the run began before that: the user's program was starting up (importing,
    loading, at a priority that took a core from the boards), not running the scenario."""
    overruns = summary.get("host_overruns") or []
    joined = [b.get("first_valid_frame_s") for b in (summary.get("external_boards") or {}).values()]
    if not overruns or not joined or None in joined:
        return None
    joined_s = max(joined)
    if all(o["at_s"] < joined_s for o in overruns):
        return " and ".join(summary["external_boards"]), joined_s
    return None


def problem_counts(summary: dict) -> list[str]:
    """'3 frames with a wrong DLC at master', ...: the harness's own troubles, never silent."""
    out = []
    labels = {"undecodable": "undecodable datagram{s}", "unknown_id": "frame{s} with an ID not in the DBC",
              "wrong_dlc": "frame{s} with a wrong DLC",
              "bad_value": "frame{s} with a value the firmware rejects"}
    for board, errors in (summary.get("receive_errors") or {}).items():
        for kind, n in (errors or {}).items():
            if n:
                out.append(f"{n} {_plural(labels.get(kind, kind), n)} at {board}")
    for board, n in (summary.get("rejected_frames") or {}).items():
        if n:
            out.append(f"{n} {_plural('frame{s}', n)} failed E2E at {board}")
    for board, n in (summary.get("tx_errors") or {}).items():
        if n:
            out.append(f"{n} {_plural('frame{s}', n)} {board} could not send")
    out.extend(_bus_counts(summary))
    elsewhere = summary.get("frames_from_elsewhere") or {}
    # a tester of the user's on the bus (escooter-sil diag): its requests, named as what they are
    tester = sum(n for m, n in elsewhere.items() if m.startswith("DIAG_") and m.endswith("_REQ"))
    foreign = sum(elsewhere.values()) - tester
    if tester:
        out.append(f"{tester} diagnostic {_plural('request{s}', tester)} from a tester outside the run")
    if foreign:
        out.append(f"{foreign} {_plural('frame{s}', foreign)} on the bus that no board of this run "
                   f"sent (another sender on {summary.get('bus', 'the bus')}?)")
    missed = sum((summary.get("frames_not_recorded") or {}).values())
    if missed:
        out.append(f"{missed} {_plural('frame{s}', missed)} sent but not recorded in bus.log")
    for board, n in (summary.get("journal_errors") or {}).items():
        if n:
            out.append(f"{n} failed {_plural('write{s}', n)} to {board}'s journal")
    return out


def _bus_counts(summary: dict) -> list[str]:
    """What the CAN bus did to the frames (lockstep's modelled bus), never silent."""
    out = []
    overruns = summary.get("tx_overruns") or {}
    if sum(overruns.values()):
        worst = max(overruns, key=lambda m: overruns[m])
        n = sum(overruns.values())
        out.append(f"{n} transmit {_plural('overrun{s}', n)} (most: {worst} {overruns[worst]})")
    late = summary.get("frames_late") or {}
    if sum(late.values()):
        worst = max(late, key=lambda m: late[m])
        n = sum(late.values())
        out.append(f"{n} {_plural('frame{s}', n)} past {'its' if n == 1 else 'their'} deadline "
                   f"(most: {worst} {late[worst]})")
    for board, c in (summary.get("can_controllers") or {}).items():
        if c.get("bus_off_events"):
            n = c["bus_off_events"]
            out.append(f"{n} {_plural('bus-off{s}', n)} at {board}")
        elif c.get("error_passive_events"):
            out.append(f"{board}'s CAN controller error-passive")
    return out


def _plural(label: str, n: int) -> str:
    return label.format(s="" if n == 1 else "s")


def _when(overrun: dict) -> str:
    t = overrun.get("t_s")
    if t is not None and t >= 0:
        return f"t = {t:.2f} s"
    return f"{overrun['at_s']:.2f} s after the start (before release)"
