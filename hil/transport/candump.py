"""candump's line formats, for ``dump`` and for the frames in ``faults.log``."""

from __future__ import annotations

import re

import can

from hil.transport.filters import CAN_EFF_MASK, CAN_ERR_FLAG


def iface_label(spec) -> str:
    """The interface name candump would print. A udp_multicast group holds colons, which
    candump-log parsers split on, so that bus is called mcast0."""
    if spec.interface == "udp_multicast":
        return "mcast0"
    channel = str(spec.channel or "")
    return channel if re.fullmatch(r"[A-Za-z0-9_.-]+", channel) else spec.interface


def _id_text(msg: can.Message) -> str:
    if msg.is_error_frame:
        return f"{CAN_ERR_FLAG | (msg.arbitration_id & CAN_EFF_MASK):08X}"
    return f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"


def format_frame(msg: can.Message, iface: str) -> str:
    """candump's default line, e.g. ``  vcan0  123   [4]  DE AD BE EF``.

    As in candump, a frame without data ends in one space (``[0] ``), the length of a CAN FD
    frame has two digits, and a remote frame reads ``remote request``.
    """
    ident = _id_text(msg)
    if msg.is_fd:
        head = f"  {iface}  {ident}  [{len(msg.data):02d}] "
    else:
        head = f"  {iface}  {ident}   [{msg.dlc if msg.is_remote_frame else len(msg.data)}] "
    if msg.is_remote_frame:
        return head + " remote request"
    line = head + "".join(f" {b:02X}" for b in msg.data)
    if msg.is_error_frame:
        line += " " * (3 * (8 - len(msg.data)) + 3) + "ERRORFRAME"
    return line


def format_log_frame(msg: can.Message, iface: str) -> str:
    """candump -L's line, e.g. ``(1734567890.123456) vcan0 123#DEADBEEF``.

    Not python-can's CanutilsLogWriter (which bus.log uses): that one writes a variant with an
    R/T direction suffix, unpadded seconds and no remote-frame DLC; dump prints candump's own.
    """
    usec = round(msg.timestamp * 1_000_000)
    sec, usec = divmod(usec, 1_000_000)
    ident = _id_text(msg)
    if msg.is_remote_frame:
        body = "R" + (str(msg.dlc) if msg.dlc else "")
    elif msg.is_fd:
        flags = (1 if msg.bitrate_switch else 0) | (2 if msg.error_state_indicator else 0)
        body = f"#{flags:X}{msg.data.hex().upper()}"
    else:
        body = msg.data.hex().upper()
    return f"({sec:010d}.{usec:06d}) {iface} {ident}#{body}"
