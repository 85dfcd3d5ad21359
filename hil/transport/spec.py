"""Bus selection, one spelling for every subcommand (``run``, ``node``, ``dump``, ``replay``).

    --bus socketcan:vcan0
    --bus udp_multicast:[GROUP]:PORT   (also udp_multicast:[GROUP], udp_multicast:PORT, udp_multicast)
    --bus virtual:NAME                 (python-can's in-process virtual bus: one process only)
    -i/--interface, -c/--channel, --bus-kwargs ...  (any python-can interface, via can.cli)

Without any of these, the embedded default: SocketCAN ``vcan0`` when it exists and is up,
otherwise udp_multicast on an interface-local IPv6 group (ff01::/16; RFC 4291: such traffic never
leaves the host). ``run`` draws a group and port per run, so two runs on one machine never hear
each other; ``node``, ``dump`` and ``replay`` started by hand meet on the shared default group
ff01::e5c0:1, port 43113. Other multicast groups are refused: their traffic can leave the machine.
"""

from __future__ import annotations

import argparse
import errno
import ipaddress
import os
import random
import re
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import can.cli

from hil.errors import BusError

DEFAULT_SOCKETCAN = "vcan0"
DEFAULT_UDP_PORT = 43113
# Where hand-started nodes, dump and replay meet when no bus is given and vcan0 is not up
# (`run` draws a fresh group and port instead, so that runs never hear each other).
SHARED_UDP_GROUP = "ff01::e5c0:1"
_IFF_UP = 0x1
SPEC_FORMS = ("socketcan:IFACE", "udp_multicast:[GROUP]:PORT", "virtual:NAME",
              "or python-can's -i/--interface with -c/--channel")
VCAN_SETUP = ("sudo modprobe vcan && sudo ip link add dev {i} type vcan && "
              "sudo ip link set {i} txqueuelen 1000 && sudo ip link set up {i}")


@dataclass(frozen=True)
class BusSpec:
    interface: str  # python-can interface name
    channel: str | None
    kwargs: tuple[tuple[str, object], ...] = ()

    def __str__(self) -> str:
        if self.interface == "udp_multicast":
            return f"udp_multicast:[{self.channel}]:{dict(self.kwargs).get('port', DEFAULT_UDP_PORT)}"
        if self.interface in ("socketcan", "virtual", "escooter_inproc"):
            return f"{self.interface}:{self.channel}"
        return f"-i {self.interface}" + (f" -c {self.channel}" if self.channel else "") + (
            " --bus-kwargs " + " ".join(f"{k}={v}" for k, v in self.kwargs) if self.kwargs else "")

    @property
    def cli_args(self) -> list[str]:
        """How to spell this bus on another escooter-sil command line."""
        if self.interface in ("socketcan", "udp_multicast", "virtual", "escooter_inproc"):
            return ["--bus", str(self)]
        args = ["-i", self.interface] + (["-c", self.channel] if self.channel else [])
        if self.kwargs:
            args += ["--bus-kwargs", *(f"{k}={v}" for k, v in self.kwargs)]
        return args


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """--bus SPEC plus python-can's own -i/-c/--bus-kwargs arguments."""
    parser.add_argument("--bus", metavar="SPEC", default=None,
                        help="socketcan:IFACE, udp_multicast:[GROUP]:PORT (GROUP in ff01::/16) or "
                             "virtual:NAME (default: socketcan:vcan0 if it is up, else "
                             "udp_multicast on an interface-local ff01:: group: a fresh one "
                             f"for `run`, [{SHARED_UDP_GROUP}]:{DEFAULT_UDP_PORT} otherwise)")
    can.cli.add_bus_arguments(parser, group_title="python-can bus arguments (instead of --bus)")


def parse_spec(text: str) -> BusSpec:
    kind, _, rest = text.partition(":")
    if kind == "socketcan":
        if not re.fullmatch(r"[A-Za-z0-9_.-]{1,15}", rest):
            raise BusError(f"bus spec {text!r}: socketcan needs an interface name, e.g. socketcan:vcan0")
        return BusSpec("socketcan", rest)
    if kind == "virtual":
        if not rest:
            raise BusError(f"bus spec {text!r}: virtual needs a channel name, e.g. virtual:bench")
        return BusSpec("virtual", rest)
    if kind == "udp_multicast":
        group, port = None, DEFAULT_UDP_PORT
        m = re.fullmatch(r"(?:\[([^\]]*)\])?(?::?(\d+))?", rest)
        if m is None:
            raise BusError(f"bus spec {text!r}: write udp_multicast:[GROUP]:PORT, "
                           "e.g. udp_multicast:[ff01::e5c0:1]:43113")
        if m.group(1):
            group = m.group(1)
        if m.group(2):
            port = int(m.group(2))
            if not 1024 <= port <= 65535:
                raise BusError(f"bus spec {text!r}: port must be in 1024..65535")
        group = check_group(group) if group else fresh_group()
        return BusSpec("udp_multicast", group, (("port", port),))
    raise BusError(f"unknown bus spec {text!r}; use {', '.join(SPEC_FORMS)}")


def check_group(group: str) -> str:
    try:
        addr = ipaddress.ip_address(group)
    except ValueError:
        raise BusError(f"udp_multicast group {group!r} is not an IP address") from None
    if not (addr.version == 6 and addr in ipaddress.ip_network("ff01::/16")):
        raise BusError(f"udp_multicast group {group} refused: only interface-local IPv6 groups "
                       "(ff01::/16) are used, because they never leave this host")
    return str(addr)


def fresh_group(rng: random.Random | None = None) -> str:
    """A per-run interface-local group: ff01::e5c0:XXXX:XXXX."""
    rng = rng or random.SystemRandom()
    return f"ff01::e5c0:{rng.randrange(1, 0xFFFF):x}:{rng.randrange(1, 0xFFFF):x}"


def socketcan_state(iface: str) -> str:
    """'up', 'down' or 'missing', from sysfs."""
    p = Path("/sys/class/net") / iface
    if not p.exists():
        return "missing"
    try:
        flags = int((p / "flags").read_text().strip(), 16)
    except (OSError, ValueError):
        return "down"
    return "up" if flags & _IFF_UP else "down"


def default_spec(fresh: bool = True) -> BusSpec:
    """vcan0 when up; else udp_multicast on a fresh ff01:: group and port (``fresh``, for a run)
    or on the shared one (for processes started separately that must find each other)."""
    if socketcan_state(DEFAULT_SOCKETCAN) == "up":
        return BusSpec("socketcan", DEFAULT_SOCKETCAN)
    return default_udp_spec(fresh)


def default_udp_spec(fresh: bool) -> BusSpec:
    """udp_multicast on a fresh ff01:: group and port, or on the shared one."""
    if not fresh:
        return BusSpec("udp_multicast", SHARED_UDP_GROUP, (("port", DEFAULT_UDP_PORT),))
    rng = random.SystemRandom()
    return BusSpec("udp_multicast", fresh_group(rng), (("port", rng.randrange(43000, 48999)),))


def spec_from_args(args: argparse.Namespace, fresh: bool = False) -> BusSpec:
    """The bus the user chose with --bus or -i/-c/--bus-kwargs, else the embedded default
    (``fresh``: a group of its own, for `run`)."""
    interface = getattr(args, "interface", None)
    if args.bus and interface:
        raise BusError("give either --bus or -i/--interface, not both")
    if args.bus:
        return parse_spec(args.bus)
    if interface:
        kwargs = dict(getattr(args, "bus_kwargs", {}) or {})
        for key in ("bitrate", "fd", "data_bitrate", "timing"):
            if getattr(args, key, None) is not None:
                kwargs[key] = getattr(args, key)
        channel = getattr(args, "channel", None)
        if interface == "udp_multicast":  # the same groups as --bus: never python-can's default
            if channel:
                channel = check_group(channel)
            else:
                default = default_udp_spec(fresh)
                channel = default.channel
                kwargs = {**dict(default.kwargs), **kwargs}  # a --bus-kwargs port wins
        return BusSpec(interface, channel, tuple(sorted(kwargs.items())))
    if getattr(args, "channel", None):
        raise BusError("-c/--channel needs -i/--interface (or use --bus)")
    return default_spec(fresh)


def check_for_processes(spec: BusSpec, what: str) -> None:
    """Boards in separate processes need a bus between processes: python-can's virtual bus
    (and ours) only reach within one process."""
    if is_process_local(spec):
        raise BusError(f"{spec}: an in-process bus, which {what} cannot use: its boards are "
                       "separate processes that would never hear each other; use --lockstep, "
                       "or a bus between processes (socketcan:vcan0, udp_multicast)")


def probe(spec: BusSpec) -> None:
    """Open the bus once and close it: a missing interface or a refused group is found before
    anything starts, not by the first board that tries."""
    open_bus(spec).shutdown()


def open_bus(spec: BusSpec, can_filters=None) -> can.BusABC:
    """Open the bus or raise BusError with one line naming the interface and the fix. Every
    bus the CLI opens comes through here, so the multicast scope is checked on every path."""
    if spec.interface == "udp_multicast":
        if not spec.channel:
            raise BusError("udp_multicast needs an ff01::/16 group (-c GROUP or --bus "
                           "udp_multicast:[GROUP]:PORT); python-can's default group leaves the host")
        check_group(spec.channel)
    if spec.interface == "socketcan":
        if not spec.channel:  # python-can would look for one in its config files
            raise BusError("socketcan needs an interface (-c IFACE or --bus socketcan:IFACE)")
        state = socketcan_state(spec.channel)
        if state == "missing":
            raise BusError(f"socketcan:{spec.channel}: no such interface; create it with: "
                           + VCAN_SETUP.format(i=spec.channel))
        if state == "down":
            raise BusError(f"socketcan:{spec.channel}: interface is down; bring it up with: "
                           f"sudo ip link set up {spec.channel}")
    kwargs: dict[str, Any] = dict(spec.kwargs)  # the interface's own: python-can checks them
    if spec.interface == "udp_multicast":
        kwargs.setdefault("hop_limit", 1)
    try:
        bus = can.Bus(interface=spec.interface, channel=spec.channel, can_filters=can_filters, **kwargs)
    except PermissionError as exc:
        raise BusError(f"{spec}: permission denied ({exc.strerror}); run with CAP_NET_RAW or "
                       "check the interface's permissions") from None
    except OSError as exc:
        if exc.errno in (errno.EAFNOSUPPORT, errno.EPROTONOSUPPORT):
            raise BusError(f"{spec}: this kernel has no SocketCAN support; use a Linux kernel with "
                           "the can and vcan modules, or --bus udp_multicast") from None
        raise BusError(f"{spec}: cannot open the bus ({exc.strerror or exc})") from None
    except (can.CanError, ValueError, ImportError) as exc:
        raise BusError(f"{spec}: cannot open the bus ({exc})") from None
    if spec.interface == "udp_multicast":
        _tune_udp_socket(bus)
    return bus


IPV6_MULTICAST_ALL = 29  # Linux <linux/in6.h>; not exported by Python's socket module


def _tune_udp_socket(bus: can.BusABC, size: int = 4 << 20) -> None:
    """Two Linux defaults that hurt a CAN-over-multicast bus:

    - a socket bound to a port hears every group joined on the host at that port
      (IPV6_MULTICAST_ALL = 1), so two runs on one port would hear each other: switch it off;
    - bursts of thousands of frames/s overflow the default ~200 kB receive buffer: enlarge it
      (SO_RCVBUFFORCE needs CAP_NET_ADMIN; otherwise SO_RCVBUF, capped by rmem_max).

    python-can has no option for either and no public socket object: the options are set on a
    duplicate of its public ``fileno()`` (the same kernel socket), closed afterwards, so
    python-can's own socket object is left untouched.
    """
    with socket.socket(fileno=os.dup(bus.fileno())) as sock:
        if sock.family == socket.AF_INET6:
            try:
                sock.setsockopt(socket.IPPROTO_IPV6, IPV6_MULTICAST_ALL, 0)
            except OSError:
                pass  # a kernel before 4.20 has no such option
        for opt in (getattr(socket, "SO_RCVBUFFORCE", None), socket.SO_RCVBUF):
            if opt is None:
                continue
            try:
                sock.setsockopt(socket.SOL_SOCKET, opt, size)
                return
            except OSError:
                continue


def is_process_local(spec: BusSpec) -> bool:
    return spec.interface in ("virtual", "escooter_inproc")


def has_bus_timing(spec: BusSpec) -> bool:
    """Whether the bus has arbitration, frame times and CAN controllers of its own (a real
    interface: socketcan can0, an adapter's driver); udp_multicast and vcan have none, and a
    real-time run emulates each board's controller over them (``hil.canbus.realtime``)."""
    if spec.interface in ("udp_multicast", "virtual", "escooter_inproc"):
        return False
    return not (spec.interface == "socketcan" and str(spec.channel or "").startswith("vcan"))


def timing_of(spec: BusSpec) -> str:
    """What a real-time run's summary says of its bus's timing."""
    if has_bus_timing(spec):
        return f"{spec}: the hardware's own (arbitration, frame times, its controllers)"
    return (f"{spec}: no bus timing of its own (every frame as fast as the host sends it); each "
            "board's CAN controller emulated: fault confinement, bus-off, no arbitration")

