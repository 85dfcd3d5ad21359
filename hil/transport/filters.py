"""candump's frame filters, shared by ``dump`` and ``replay``.

  ID:MASK   passes when frame_id & MASK == ID & MASK
  ID~MASK   passes when frame_id & MASK != ID & MASK
Several filters are OR'ed; an 8-digit ID is a 29-bit (extended) one.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import can
from can import typechecking

from hil.errors import EscooterError

# SocketCAN's can_id flags (linux/can.h); candump filters compare them too.
CAN_EFF_FLAG = 0x80000000
CAN_RTR_FLAG = 0x40000000
CAN_ERR_FLAG = 0x20000000
CAN_EFF_MASK = 0x1FFFFFFF


class FilterError(EscooterError, ValueError):
    """A filter that is not in candump's ID:MASK or ID~MASK syntax."""


@dataclass(frozen=True)
class CanFilter:
    """One candump filter: ``can_id`` and ``can_mask`` on SocketCAN's 32-bit can_id with flags."""

    can_id: int
    can_mask: int
    invert: bool = False

    def matches(self, msg: can.Message) -> bool:
        same = (socketcan_id(msg) & self.can_mask) == (self.can_id & self.can_mask)
        return same != self.invert

    def __str__(self) -> str:
        return f"{self.can_id:X}{'~' if self.invert else ':'}{self.can_mask:X}"


_FILTER_RE = re.compile(r"([0-9A-Fa-f]{1,8})([:~])([0-9A-Fa-f]{1,8})")


def parse_filter(text: str) -> CanFilter:
    m = _FILTER_RE.fullmatch(text.strip())
    if m is None:
        raise FilterError(f"filter {text!r}: write ID:MASK or ID~MASK in hex, e.g. 100:7FF "
                          "(passes ID 0x100) or 700~700 (passes all but 0x700-0x7FF)")
    can_id, can_mask = int(m.group(1), 16), int(m.group(3), 16)
    if len(m.group(1)) == 8:  # like candump: 8 digits name a 29-bit ID
        can_id |= CAN_EFF_FLAG
    # Error frames are never selected by ID filters (candump clears the bit as well).
    return CanFilter(can_id, can_mask & ~CAN_ERR_FLAG, m.group(2) == "~")


def parse_filters(texts) -> tuple[CanFilter, ...]:
    return tuple(parse_filter(t) for t in texts or ())


def passes(msg: can.Message, filters: tuple[CanFilter, ...]) -> bool:
    """No filters pass everything; otherwise any one filter passing is enough (candump's OR)."""
    return not filters or any(f.matches(msg) for f in filters)


def bus_filters(filters: tuple[CanFilter, ...]) -> list[dict] | None:
    """python-can ``can_filters`` that let through at least what ``filters`` pass, or None.

    Only ID:MASK filters can be pushed down (a single ID~MASK may pass anything); the flag bits
    are left out, so the bus passes a superset and ``passes`` decides exactly.
    """
    if not filters or any(f.invert for f in filters):
        return None
    return [{"can_id": f.can_id & CAN_EFF_MASK, "can_mask": f.can_mask & CAN_EFF_MASK}
            for f in filters]


def socketcan_id(msg: can.Message) -> int:
    can_id = msg.arbitration_id & CAN_EFF_MASK
    if msg.is_extended_id:
        can_id |= CAN_EFF_FLAG
    if msg.is_remote_frame:
        can_id |= CAN_RTR_FLAG
    if msg.is_error_frame:
        can_id |= CAN_ERR_FLAG
    return can_id


def acceptance_filters(ids) -> list[typechecking.CanFilter]:
    """python-can ``can_filters`` passing exactly these 11-bit IDs: a board's receive list, as a
    CAN controller's acceptance filters would hold it."""
    return [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in sorted(ids)]


def exact_ids(filters) -> frozenset[int] | None:
    """The IDs of a filter list made only of exact 11-bit matches (then a set lookup decides a
    frame), or None when the filters need the general mask test."""
    if filters and all(f.get("can_mask") == 0x7FF and not f.get("extended") for f in filters):
        return frozenset(f["can_id"] for f in filters)
    return None
