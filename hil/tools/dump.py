"""The dump tool's library side: what a frame decodes to, and the loop that prints (and
records) the frames of a bus like candump (``escooter-sil dump``, ``hil.cli.dump``)."""

from __future__ import annotations

import os
import selectors
import sys
import time

import can

import can_dbc
from firmware.hal.can_port import WRONG_LENGTH, FrameCheck
from hil.errors import BusError
from hil.transport.filters import passes

POLL_S = 0.1  # how often a blocked receive looks at the stop flag


class Decoder:
    """``NAME Signal=value unit ...`` of a frame the DBC knows, choices by name; else ''. The
    frame is judged as its receivers judge it (``FrameCheck``): a wrong length or a payload that
    does not decode is said instead of values, a CRC that does not match is said after them."""

    def __init__(self, db):
        self._checks = {(m.frame_id, bool(m.is_extended_frame)): FrameCheck(m, sequence=False)
                        for m in db.messages}

    def __call__(self, msg: can.Message) -> str:
        check = self._checks.get((msg.arbitration_id, bool(msg.is_extended_id)))
        if check is None or msg.is_remote_frame or msg.is_error_frame:
            return ""
        values = check.values(msg.data)
        if values == WRONG_LENGTH:  # cantools would decode a longer frame without a word
            return f"{check.name} (wrong length: {len(msg.data)} bytes, the DBC says {check.length})"
        if isinstance(values, str):
            return f"{check.name} (cannot decode)"
        parts = [check.name]
        for name, value in can_dbc.named(check.msg, values).items():
            unit = check.msg.get_signal_by_name(name).unit
            text = f"{value:.10g}" if isinstance(value, float) else str(value)
            parts.append(f"{name}={text}" + (f" {unit}" if unit and unit != "-" else ""))
        if not check.crc_ok(msg.data):
            parts.append("(bad CRC: its receivers reject it)")
        return " ".join(parts)


def follow(bus, filters, fmt, iface, decode, record, count, timeout, stop) -> int:
    """Print (and record) frames until COUNT, the timeout, a signal or a closed stdout."""
    out = sys.stdout
    printed = 0
    last = time.monotonic()
    while not stop.stopped and (count is None or printed < count):
        wait = POLL_S if timeout is None else max(0.0, min(POLL_S, last + timeout - time.monotonic()))
        try:
            msg = bus.recv(wait)
        except can.CanError as exc:
            raise BusError(f"{bus.channel_info}: receive failed ({exc})") from None
        if msg is None or not passes(msg, filters):
            if timeout is not None and time.monotonic() - last >= timeout:
                break
            continue
        last = time.monotonic()
        line = fmt(msg, iface)
        if decode is not None:
            decoded = decode(msg)
            if decoded:
                line += "  " + decoded
        try:
            out.write(line + "\n")
            out.flush()  # one line at a time: the reader is often a pipe
        except BrokenPipeError:
            # The reader went away (| head). Point stdout at /dev/null so the interpreter's
            # final flush does not complain, and end quietly.
            os.dup2(os.open(os.devnull, os.O_WRONLY), out.fileno())
            break
        if record is not None:
            msg.channel = iface  # the record names the interface the way the lines do
            record.on_message_received(msg)
        printed += 1
    return printed


LISTENING = b"listening on"  # the line dump prints on stderr once its bus is open


def wait_listening(proc, timeout: float = 15.0) -> str:
    """For a tool that started dump (a test, a benchmark): read its stderr until it says it
    listens, a wait instead of a bare sleep. Returns what stderr said so far."""
    sel = selectors.DefaultSelector()
    sel.register(proc.stderr, selectors.EVENT_READ)
    seen = b""
    deadline = time.monotonic() + timeout
    try:
        while LISTENING not in seen:
            left = deadline - time.monotonic()
            if left <= 0 or proc.poll() is not None:
                raise RuntimeError(f"dump did not start listening: {seen.decode(errors='replace')!r}")
            if sel.select(left):
                seen += os.read(proc.stderr.fileno(), 4096)
    finally:
        sel.close()
    return seen.decode()
