"""Bus specs, the edge wrapper and the in-process bus."""

import random

import can
import pytest

from hil.errors import BusError
from hil.transport.edge import EdgeBus
from hil.transport.filters import acceptance_filters
from hil.transport.spec import BusSpec, default_spec, open_bus, parse_spec


def group_and_port():
    rng = random.Random()
    return f"ff01::e5c0:{rng.randrange(1, 0xFFFF):x}:{rng.randrange(1, 0xFFFF):x}", rng.randrange(43000, 48999)


@pytest.mark.parametrize("text,expect", [
    ("socketcan:vcan1", BusSpec("socketcan", "vcan1")),
    ("virtual:bench", BusSpec("virtual", "bench")),
    ("udp_multicast:[ff01::e5c0:1]:44000", BusSpec("udp_multicast", "ff01::e5c0:1", (("port", 44000),))),
    ("udp_multicast:[ff01::7]", BusSpec("udp_multicast", "ff01::7", (("port", 43113),))),
])
def test_parse_spec_forms_and_round_trip(text, expect):
    spec = parse_spec(text)
    assert spec == expect
    assert parse_spec(str(spec)) == spec  # what `run` prints is what `dump --bus` takes


def test_bare_udp_multicast_draws_a_fresh_interface_local_group():
    a, b = parse_spec("udp_multicast"), parse_spec("udp_multicast:45001")
    assert a.channel.startswith("ff01::") and b.channel.startswith("ff01::")
    assert a.channel != b.channel and dict(b.kwargs)["port"] == 45001


@pytest.mark.parametrize("text", ["udp_multicast:[ff02::1]:43000", "udp_multicast:[239.0.0.1]:43000",
                                  "udp_multicast:[ff05::1]", "udp_multicast:[224.0.0.1]"])
def test_groups_that_can_leave_the_host_are_refused(text):
    with pytest.raises(BusError, match="interface-local"):
        parse_spec(text)


def test_default_without_vcan0_is_a_fresh_ff01_group(monkeypatch):
    monkeypatch.setattr("hil.transport.spec.socketcan_state", lambda iface: "missing")
    a, b = default_spec(), default_spec()
    assert a.interface == "udp_multicast" and a.channel.startswith("ff01::")
    assert (a.channel, a.kwargs) != (b.channel, b.kwargs)
    # Processes started by hand (node, dump, replay) must find each other: one shared group.
    assert default_spec(fresh=False) == default_spec(fresh=False) == BusSpec(
        "udp_multicast", "ff01::e5c0:1", (("port", 43113),))
    monkeypatch.setattr("hil.transport.spec.socketcan_state", lambda iface: "up")
    assert default_spec() == BusSpec("socketcan", "vcan0")


def test_runs_on_one_port_but_other_groups_do_not_hear_each_other():
    g1, port = group_and_port()
    g2 = g1.rsplit(":", 1)[0] + ":ffff"
    a = open_bus(parse_spec(f"udp_multicast:[{g1}]:{port}"))
    other = open_bus(parse_spec(f"udp_multicast:[{g2}]:{port}"))
    same = open_bus(parse_spec(f"udp_multicast:[{g1}]:{port}"))
    try:
        a.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        assert same.recv(2.0) is not None
        assert other.recv(0.3) is None  # Linux would deliver it without IPV6_MULTICAST_ALL = 0
    finally:
        for bus in (a, other, same):
            bus.shutdown()


def test_edge_drops_own_frames_looped_back_and_filters_exact_ids():
    g, port = group_and_port()
    spec = parse_spec(f"udp_multicast:[{g}]:{port}")
    board = EdgeBus(open_bus(spec), drop_ids={0x110}, can_filters=acceptance_filters({0x100, 0x90}))
    peer = open_bus(spec)
    try:
        board.send(can.Message(arbitration_id=0x110, data=b"own", is_extended_id=False))
        for fid in (0x120, 0x100, 0x90):
            peer.send(can.Message(arbitration_id=fid, data=b"x", is_extended_id=False))
        got = []
        while (msg := board.recv(1.0)) is not None:
            got.append(msg.arbitration_id)
        assert got == [0x100, 0x90]
        assert board.dropped_own == 1  # its own frame came back and was dropped at the edge
    finally:
        board.shutdown()
        peer.shutdown()


def test_inproc_bus_shares_frames_applies_filters_and_keeps_timestamps():
    a = can.Bus(interface="escooter_inproc", channel="t-inproc", iface="sil0")
    b = can.Bus(interface="escooter_inproc", channel="t-inproc", can_filters=acceptance_filters({0x80}))
    c = can.Bus(interface="escooter_inproc", channel="t-inproc")
    try:
        m = can.Message(arbitration_id=0x80, data=b"\x01", is_extended_id=False, timestamp=1.25)
        a.send(m)
        a.send(can.Message(arbitration_id=0x81, data=b"\x02", is_extended_id=False))
        got_b = b.recv(0)
        assert got_b is m and got_b.timestamp == 1.25 and got_b.channel == "sil0"
        assert b.recv(0) is None  # 0x81 filtered at send time
        assert c.pending() == 2 and a.pending() == 0  # no own frames
        drained = c.drain()  # lockstep's fast path: what recv(0) would give, in send order
        assert [f.arbitration_id for f in drained] == [0x80, 0x81]
        assert c.pending() == 0 and c.drain() == [] and c.recv(0) is None
    finally:
        for bus in (a, b, c):
            bus.shutdown()


def test_inproc_routes_follow_buses_and_filters_that_change():
    """The receivers of an ID are worked out once and kept: a bus that joins later, a filter
    that changes and a bus that leaves must each be seen by the next frame, not the cached
    route (a lockstep board restarted by a kill fault is such a late joiner)."""
    def frame(arbitration_id=0x80, extended=False):
        return can.Message(arbitration_id=arbitration_id, data=b"\x01", is_extended_id=extended)

    a = can.Bus(interface="escooter_inproc", channel="t-routes")
    b = can.Bus(interface="escooter_inproc", channel="t-routes", can_filters=acceptance_filters({0x80}))
    late = None
    try:
        a.send(frame())  # route of 0x80 worked out and kept: b only
        late = can.Bus(interface="escooter_inproc", channel="t-routes",
                       can_filters=acceptance_filters({0x80}))
        a.send(frame())
        assert b.pending() == 2 and late.pending() == 1
        b.set_filters(acceptance_filters({0x81}))
        a.send(frame())
        assert b.pending() == 2 and late.pending() == 2  # b no longer listens to 0x80
        late.shutdown()
        a.send(frame())  # a bus that left is no receiver (and no error)
        assert late.pending() == 2
        a.send(frame(0x81, extended=True))  # a 29-bit ID is not the 11-bit one of the filter
        assert b.pending() == 2
    finally:
        for bus in (a, b, late):
            if bus is not None:
                bus.shutdown()


def test_socketcan_missing_interface_names_the_fix(monkeypatch):
    monkeypatch.setattr("hil.transport.spec.socketcan_state", lambda iface: "missing")
    with pytest.raises(BusError, match=r"socketcan:vcan7: no such interface.*ip link add dev vcan7"):
        open_bus(parse_spec("socketcan:vcan7"))
    monkeypatch.setattr("hil.transport.spec.socketcan_state", lambda iface: "down")
    with pytest.raises(BusError, match="ip link set up vcan7"):
        open_bus(parse_spec("socketcan:vcan7"))
