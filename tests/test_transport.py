"""Bus specs, the edge wrapper and the in-process bus."""

import copy
import inspect
import os
import pickle
import socket

import can
import pytest

import can_dbc
from firmware.hal.can_port import CanPort
from hil.errors import BusError
from hil.transport.edge import EdgeBus
from hil.transport.filters import acceptance_filters
from hil.transport.inproc import FrozenMessage
from hil.transport.spec import IPV6_MULTICAST_ALL, BusSpec, default_spec, open_bus, parse_spec
from tests.cli import udp_bus, udp_group_and_port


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


def socket_option(bus: can.BusABC, level: int, option: int) -> int:
    """An option of the bus's socket, read through a duplicate of its public fileno()."""
    with socket.socket(fileno=os.dup(bus.fileno())) as sock:
        return sock.getsockopt(level, option)


def test_runs_on_one_port_but_other_groups_do_not_hear_each_other():
    g1, port = udp_group_and_port()
    g2 = g1.rsplit(":", 1)[0] + ":ffff"
    a = open_bus(parse_spec(f"udp_multicast:[{g1}]:{port}"))
    other = open_bus(parse_spec(f"udp_multicast:[{g2}]:{port}"))
    same = open_bus(parse_spec(f"udp_multicast:[{g1}]:{port}"))
    # The same bus as python-can opens it, not tuned: Linux hands it the other group's frames.
    untuned = can.Bus(interface="udp_multicast", channel=g2, port=port, hop_limit=1)
    try:
        assert socket_option(other, socket.IPPROTO_IPV6, IPV6_MULTICAST_ALL) == 0
        assert socket_option(untuned, socket.IPPROTO_IPV6, IPV6_MULTICAST_ALL) == 1
        a.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        assert same.recv(2.0) is not None
        assert untuned.recv(2.0) is not None  # what the tuning is there to prevent
        assert other.recv(0.3) is None
    finally:
        for bus in (a, other, same, untuned):
            bus.shutdown()


def test_udp_receive_buffer_is_enlarged_beyond_the_kernel_default():
    bus = open_bus(parse_spec(udp_bus()))
    try:
        with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as fresh:
            default = fresh.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        assert socket_option(bus, socket.SOL_SOCKET, socket.SO_RCVBUF) > default
    finally:
        bus.shutdown()


def test_edge_drops_own_frames_looped_back_and_filters_exact_ids():
    spec = parse_spec(udp_bus())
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


def test_inproc_bus_applies_filters_and_keeps_timestamps():
    a = can.Bus(interface="escooter_inproc", channel="t-inproc", iface="sil0")
    b = can.Bus(interface="escooter_inproc", channel="t-inproc", can_filters=acceptance_filters({0x80}))
    c = can.Bus(interface="escooter_inproc", channel="t-inproc")
    masked = can.Bus(interface="escooter_inproc", channel="t-inproc",
                     can_filters=[{"can_id": 0x120, "can_mask": 0x7F0, "extended": True}])
    try:
        a.send(can.Message(arbitration_id=0x80, data=b"\x01", is_extended_id=False, timestamp=1.25))
        a.send(can.Message(arbitration_id=0x81, data=b"\x02", is_extended_id=False))
        a.send(can.Message(arbitration_id=0x12F, data=b"\x03", is_extended_id=True))
        got_b = b.recv(0)
        assert got_b.arbitration_id == 0x80 and got_b.timestamp == 1.25 and got_b.channel == "sil0"
        assert b.recv(0) is None  # 0x81 filtered at send time
        assert [m.arbitration_id for m in masked.drain()] == [0x12F]  # ID and mask, 29-bit only
        assert c.pending() == 3 and a.pending() == 0  # no own frames
        drained = c.drain()  # lockstep's fast path: what recv(0) would give, in send order
        assert [f.arbitration_id for f in drained] == [0x80, 0x81, 0x12F]
        assert c.pending() == 0 and c.drain() == [] and c.recv(0) is None
    finally:
        for bus in (a, b, c, masked):
            bus.shutdown()


def test_inproc_every_receiver_gets_its_own_message():
    """python-can's contract (its back-to-back test_unique_message_instances): what a receiver
    does to its message, data included, reaches no other receiver and not the sender."""
    a = can.Bus(interface="escooter_inproc", channel="t-own", iface="sil0")
    b = can.Bus(interface="escooter_inproc", channel="t-own")
    c = can.Bus(interface="escooter_inproc", channel="t-own")
    try:
        sent = can.Message(arbitration_id=0x80, data=bytearray(b"\x01\x02"), is_extended_id=False,
                           timestamp=1.25)
        a.send(sent)
        got_b, got_c = b.recv(0), c.recv(0)
        assert got_b is not got_c and sent not in (got_b, got_c)
        assert got_b.equals(sent, check_channel=False) and got_b.channel == "sil0" and got_b.is_rx
        assert sent.channel is None  # the sender's message is not touched
        got_b.data[0] = 0xFF
        got_b.timestamp, got_b.arbitration_id, got_b.channel = 9.0, 0x99, "other"
        assert got_c.data == sent.data == b"\x01\x02"
        assert (got_c.timestamp, got_c.arbitration_id, got_c.channel) == (1.25, 0x80, "sil0")
        assert (sent.timestamp, sent.arbitration_id) == (1.25, 0x80)
        sent.data[1] = 0xEE  # nor does the sender reach what was received
        assert got_c.data == b"\x01\x02"
    finally:
        for bus in (a, b, c):
            bus.shutdown()


def test_inproc_own_messages_come_back_as_copies_marked_sent():
    a = can.Bus(interface="escooter_inproc", channel="t-echo", receive_own_messages=True)
    b = can.Bus(interface="escooter_inproc", channel="t-echo")
    try:
        sent = can.Message(arbitration_id=0x80, data=b"\x01", is_extended_id=False, is_rx=False)
        a.send(sent)
        echo, got = a.recv(0), b.recv(0)
        assert sent not in (echo, got) and echo is not got
        assert not echo.is_rx and got.is_rx  # as python-can's virtual and socketcan mark them
        assert echo.equals(sent, check_channel=False) and echo.channel == got.channel == "t-echo"
        assert got.equals(sent, check_channel=False, check_direction=False)
        echo.data[0] = 0xFF
        assert got.data == sent.data == b"\x01"
        assert a.pending() == b.pending() == 0  # one each
    finally:
        a.shutdown()
        b.shutdown()


def test_inproc_shares_frozen_messages_which_no_receiver_can_change():
    a = can.Bus(interface="escooter_inproc", channel="t-frozen", iface="sil0")
    b = can.Bus(interface="escooter_inproc", channel="t-frozen")
    c = can.Bus(interface="escooter_inproc", channel="t-frozen")
    try:
        frame = FrozenMessage(arbitration_id=0x80, data=b"\x01\x02", is_extended_id=False,
                              timestamp=1.25, channel="sil0")
        a.send(frame)
        got = b.recv(0)
        assert got is frame and c.recv(0) is frame
        for change in (lambda: setattr(got, "timestamp", 2.0), lambda: setattr(got, "channel", "x"),
                       lambda: delattr(got, "dlc"), lambda: setattr(got, "__class__", can.Message)):
            with pytest.raises(AttributeError):
                change()
        with pytest.raises(TypeError):
            got.data[0] = 0xFF
        mine = copy.copy(got)  # what a receiver that needs to change a frame does
        mine.data[0], mine.timestamp = 0xFF, 2.0
        assert type(mine) is can.Message and frame.data == b"\x01\x02" and frame.timestamp == 1.25
        with can.Bus(interface="escooter_inproc", channel="t-frozen",
                     receive_own_messages=True) as d:
            d.send(frame)  # its own frame comes back marked sent: a copy, not the shared one
            echo = d.recv(0)
            assert echo is not frame and not echo.is_rx
            assert b.recv(0) is frame and c.recv(0) is frame
        # Without a channel it is not what a receiver gets: each one gets its own copy.
        a.send(FrozenMessage(arbitration_id=0x80, data=b"\x03", is_extended_id=False))
        got_b, got_c = b.recv(0), c.recv(0)
        assert got_b is not got_c and got_b.channel == got_c.channel == "sil0"
    finally:
        for bus in (a, b, c):
            bus.shutdown()


def test_frozen_message_is_built_like_a_can_message_and_keeps_no_buffer_it_was_given():
    # FrozenMessage passes its parameters on to can.Message by position: a python-can that
    # adds or reorders parameters must be noticed here, not by frames with shifted fields.
    def parameters(function):
        return [(p.name, p.default) for p in inspect.signature(function).parameters.values()][1:]
    assert parameters(FrozenMessage.__new__) == parameters(can.Message.__init__)
    fields = dict(timestamp=1.5, arbitration_id=0x123456, is_extended_id=True, channel="sil0",
                  data=bytearray(range(12)), is_fd=True, is_rx=False, bitrate_switch=True,
                  error_state_indicator=True)
    frozen = FrozenMessage(**fields)
    assert frozen.equals(can.Message(**fields)) and frozen.dlc == 12
    assert type(frozen.data) is bytes
    fields["data"][0] = 0xFF  # the buffer it was built from
    assert frozen.data[0] == 0
    thawed = pickle.loads(pickle.dumps(frozen))
    assert type(thawed) is FrozenMessage and thawed.equals(frozen)


def test_can_port_builds_the_frame_type_it_is_given():
    db = can_dbc.default_database()
    port = CanPort(db, "MASTER")
    frame = port.encode("MASTER_TORQUE_CMD_L", {"TorqueCmd": 1.0, "Enable": 1}, timestamp=0.5)
    # Real time stamps the frames a board sends (hil.running.realtime): by default they can be changed.
    assert type(frame) is can.Message and frame.channel is None
    port.frame_type, port.frame_channel = FrozenMessage, "sil0"
    frozen = port.encode("MASTER_TORQUE_CMD_L", {"TorqueCmd": 1.0, "Enable": 1}, timestamp=0.5)
    assert type(frozen) is FrozenMessage and frozen.channel == "sil0" and frozen.timestamp == 0.5
    receiver = CanPort(db, "MOTOR_L")  # both pass its E2E checks: CRC and counter right
    assert receiver.decode(frame)[1]["TorqueCmd"] == receiver.decode(frozen)[1]["TorqueCmd"] == 1.0


def test_inproc_bus_shut_down_neither_sends_nor_receives():
    a = can.Bus(interface="escooter_inproc", channel="t-shut")
    b = can.Bus(interface="escooter_inproc", channel="t-shut")
    try:
        b.shutdown()
        b.shutdown()  # twice is fine, as python-can's buses allow
        a.send(can.Message(arbitration_id=0x80, data=b"\x01", is_extended_id=False))
        assert b.pending() == 0
        with pytest.raises(can.CanOperationError):
            b.send(can.Message(arbitration_id=0x80, data=b"\x01", is_extended_id=False))
    finally:
        a.shutdown()
        b.shutdown()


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
