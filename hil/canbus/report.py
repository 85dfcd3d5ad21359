"""The tables a CAN bus design is read from: every vehicle message's worst-case response time
(``hil.canbus.timing``) against its deadline and against the modelled bus at the critical
instant (``escooter-sil dbc --timing``)."""

from __future__ import annotations

from hil.canbus.timing import analyse, blocking_frame_id, worst_case_release


def _ms(seconds: float | None) -> str:
    return "unbounded" if seconds is None else f"{seconds * 1e3:.3f}"


def timing_table(db, control_rate_hz: float, bitrate: int) -> tuple[str, int]:
    """(the table, how many messages can miss their deadline)."""
    rows = analyse(db, control_rate_hz, bitrate)
    simulated = worst_case_release(db, control_rate_hz, bitrate)
    blocker = blocking_frame_id(db, control_rate_hz)
    lines = [f"Worst-case response times at {bitrate / 1e3:g} kbit/s, {control_rate_hz:g} Hz "
             "(Davis, Burns, Bril, Lukkien 2007; worst-case bit stuffing)",
             f"{'ID':>5}  {'message':<22} {'period ms':>9} {'deadline ms':>11} {'frame us':>8} "
             f"{'R ms':>9} {'modelled ms':>11} {'of R':>6}   verdict"]
    for r in rows:
        sim = simulated.get(r.msg.frame_id)
        share = f"{100 * sim / r.response_s:.0f}%" if sim is not None and r.response_s else "-"
        verdict = "MISSES" if r.misses else "ok"
        share += "*" if r.msg.frame_id == blocker else " "
        lines.append(f"0x{r.msg.frame_id:03X}  {r.msg.name:<22} {r.period_s * 1e3:>9g} "
                     f"{r.deadline_s * 1e3:>11g} {r.frame_s * 1e6:>8.0f} {_ms(r.response_s):>9} "
                     f"{_ms(sim):>11} {share:>7} {verdict}")
    misses = sum(r.misses for r in rows)
    lines.append(f"\n{misses} of {len(rows)} messages can miss their deadline" if misses
                 else f"\nevery one of the {len(rows)} messages meets its deadline")
    lines.append("R: the analysis; modelled: the longest response of the modelled bus with every "
                 "message queued together, the longest frame one bit ahead (hil.canbus.model);\n"
                 "* that frame: it holds the bus when the others are queued, so its own response "
                 "is its length")
    return "\n".join(lines), misses
