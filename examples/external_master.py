#!/usr/bin/env python3
"""A stand-alone MASTER board for escooter-sil: a starting point for a firmware team.

    python examples/external_master.py --bus udp_multicast:[ff01::e5c0:1]:43113 [--dbc FILE] [--rate HZ]
    python examples/external_master.py --bus socketcan:vcan0
    python examples/external_master.py -i socketcan -c vcan0

Only python-can, cantools and the standard library: every ID, layout, scale, cycle time,
timeout, state number and fault code comes from the DBC (docs/board-contract.md says what a
master must do). What the DBC cannot say is below as constants: the ADC/sensor figures of the
PLANT_SENSORS comment and the vehicle's geometry (spec section 2).

Timing: a control step runs on the arrival of each PLANT_SENSORS frame (the plant sends one per
period at 0 T), so the torque commands are on the bus well before the motor slaves' tick at 0.5 T.
When a sample is half a period late a step runs on our own clock instead, on the gyro rate held,
so the commands never stop. Heartbeat and HMI frames run on their own 100 ms clock from start-up.

Signs (plant/dynamics.py, plant/sensors.py): pitch theta > 0 leaning forward; AccelFwd/AccelUp
are the specific force along the body's forward/up axes, so the tilt is atan2(-f_fwd, f_up); the
gyro reads +theta' plus a zero-rate offset; C_theta = C_L + C_R > 0 pushes the body back (eq. 18),
so a forward lean needs positive torque; yaw delta > 0 turning right (left wheel ahead),
C_delta = C_L - C_R; the hall wheel speed is rotor-to-stator, so the axle speed is R*(w + theta').
"""
from __future__ import annotations

import argparse
import gc
import ipaddress
import math
import os
import re
import signal
import socket
import sys
import time
from pathlib import Path
from typing import Any

import can
import can.cli  # python-can >= 4.5: add_bus_arguments, create_bus_from_namespace
import cantools

# PLANT_SENSORS comment: 12-bit ADC, 3.3 V reference; volts -> SI = (V - zero) / sensitivity.
LSB_V, G, DEG = 3.3 / 4096, 9.80665, math.pi / 180
def accel_si(c): return (c * LSB_V - 1.65) / 0.300 * G         # 300 mV/g at 1.65 V -> m/s^2
def gyro_si(c): return (c * LSB_V - 1.23) / 0.0025 * DEG       # 2.5 mV/(deg/s) at 1.23 V -> rad/s
def handlebar_si(c): return (c * LSB_V - 1.65) / 0.010 * DEG   # 10 mV/deg at 1.65 V -> rad

R, D, IMU_H = 0.2, 0.6, 0.3  # wheel radius, track width, IMU height above the axle (m)
# Pitch PD. Our firmware's backstepping law (k1 = 15, k2 = 26.4, c1 ~ 0, g1_hat0 = -2) linearised
# at theta_ref = 0 is C = -g1_hat*((1 + k1*k2)*theta + (k1 + k2)*theta') = 794*theta + 82.8*theta'.
# The spec's model linearised, theta'' = a*theta - b*C: riderless a = 26.1, b = 0.504 gives
# s^2 + 41.7 s + 374 (wn 19 rad/s, zeta 1.08); with an 85 kg rider (CoG 0.9 m) a = 44.9,
# b = 0.233 gives s^2 + 19.3 s + 140 (wn 12 rad/s, zeta 0.82). Stable while KP > a/b (193).
KP, KD = 794.0, 83.0
# Yaw PD of spec section 5 with the riderless C3 = 6/((9 M_W + M_B) R D): Kp = wn^2/C3, Kd = 2 zeta wn/C3.
C3 = 6.0 / ((9 * 7.0 + 26.0) * R * D)
KP_YAW, KD_YAW = 10.0 ** 2 / C3, 2 * 1.0 * 10.0 / C3
TORQUE_LIMIT = 50.0   # N m per wheel, the hub motors' rating
TILT_LIMIT = 0.5      # rad: beyond it the scooter is down (our master's cutoff)
TAU_CF = 1.0          # s, complementary filter: the gyro above 1/(2 pi TAU_CF) = 0.16 Hz, the tilt below
TAU_ACC = 0.02        # s, low-pass on the differentiated axle speed and pitch rate
CAL_S, CAL_MAX_RATE = 0.5, 0.2       # gyro calibration time (s); a rate above this is motion
# PLANT_SENSORS silent: predict on the gyro, after 0.1 s torque off (Enable = 0), after 0.45 s
# FAULT (within 0.5 s of the last sample even at 100 Hz). A sample back before that resumes.
LOSS_TORQUE_OFF_S, LOSS_FAULT_S = 0.1, 0.45
# SCHED_FIFO priority once set up (see main): below the emulated boards' 10 (the HMI's 9), so
# this program preempts every normal process on the host but never holds off an emulated board.
RT_PRIORITY = 8
MOTOR_FAULT_MASK = 0x03               # over-speed, over-temperature: that wheel cannot hold torque
SENSORS, STATUS = "PLANT_SENSORS", ("MOTOR_L_STATUS", "MOTOR_R_STATUS")


def _crc_byte(c: int) -> int:  # one byte through CRC-8 polynomial 0x1D, no reflection
    for _ in range(8):
        c = ((c << 1) ^ 0x1D) & 0xFF if c & 0x80 else (c << 1) & 0xFF
    return c


CRC_TABLE = [_crc_byte(i) for i in range(256)]


def frame_crc(frame_id: int, data) -> int:
    """CRC-8/SAE-J1850 over the two ID bytes (big-endian) and every data byte but the last."""
    crc = 0xFF
    for b in (frame_id >> 8 & 0xFF, frame_id & 0xFF, *data[:-1]):
        crc = CRC_TABLE[crc ^ b]
    return crc ^ 0xFF


def clamp(x, lim): return -lim if x < -lim else lim if x > lim else x


class Master:
    def __init__(self, bus: can.BusABC, db, rate: float):
        self.bus, self.db, self.dt = bus, db, 1.0 / rate
        self.t0 = time.time()
        def choices(msg, sig):  # the DBC's value table, name -> number
            return {str(v): k for k, v in db.get_message_by_name(msg).get_signal_by_name(sig).choices.items()}
        self.S = choices("MASTER_HEARTBEAT", "NodeState")  # BOOT, CALIBRATE, BALANCE, FAULT
        self.F = choices("EMERGENCY", "FaultCode")         # NONE, SENSOR_TIMEOUT, ... TILT_LIMIT
        self.msgs = {m.name: m for m in db.messages}
        for m in db.messages:  # E2E: we write the CRC into the last byte: check the DBC agrees
            if "CRC" in m.signal_tree:
                s = m.get_signal_by_name("CRC")
                assert (s.start, s.length, s.byte_order) == (8 * m.length - 8, 8, "little_endian"), m.name
        self.rx = {self.msgs[n].frame_id: self.msgs[n] for n in (SENSORS, *STATUS)}
        self.timeout = {n: self.attr(n, "SilTimeoutCycles") * self.cycle(n) for n in (SENSORS, *STATUS)}
        self.score_limit = {n: 4 * self.attr(n, "SilTimeoutCycles") for n in self.timeout}
        self.score = dict.fromkeys(self.timeout, 0)
        self.last_rx = dict.fromkeys(self.timeout)   # receive time of the last good frame
        self.rx_counter: dict[str, int] = {}
        self.tx_counter: dict[str, int] = {}
        self.state, self.fault, self.warnings, self.warned = self.S["BOOT"], self.F["NONE"], 0, 0
        self.alive = self.ticks = 0
        # The newest PLANT_SENSORS in SI: (f_fwd, f_up, gyro, handlebar)
        self.sample: tuple[float, float, float, float] | None = None
        self.handlebar, self.torque_off = 0.0, False
        self.wheel, self.motor_faults = {"L": 0.0, "R": 0.0}, {"L": 0, "R": 0}
        self.cal: list[tuple[float, float]] = []      # (gyro, tilt) while held still
        self.gyro_offset = self.theta = self.rate = self.delta = self.yaw_rate = 0.0
        # For the accelerometer's compensation: the previous speed (None: no sample yet) and rate.
        self.v_prev: float | None = None
        self.rate_prev = 0.0
        self.a_x = self.theta_dd = 0.0

    # -- DBC helpers -------------------------------------------------------------------------
    def attr(self, name, key):
        a = self.msgs[name].dbc.attributes.get(key)
        return a.value if a else self.db.dbc.attribute_definitions[key].default_value

    def cycle(self, name) -> float:  # control-loop messages go once per period, at any rate
        return self.dt if self.attr(name, "SilControlLoop") else self.msgs[name].cycle_time / 1000

    def send(self, name, **values):
        m = self.msgs[name]
        for sig in m.signals:  # never let a value wrap: clip it to the DBC's range
            if sig.name in values and sig.minimum is not None:
                values[sig.name] = min(max(values[sig.name], sig.minimum), sig.maximum)
        protected = "CRC" in m.signal_tree
        if protected:
            values["Counter"] = self.tx_counter.get(name, 0)
            self.tx_counter[name] = (values["Counter"] + 1) % 16
            values["CRC"] = 0
        data = bytearray(m.encode(values))
        if protected:
            data[-1] = frame_crc(m.frame_id, data)
        self.bus.send(can.Message(arbitration_id=m.frame_id, data=data, is_extended_id=False))

    def log(self, text):
        print(f"[{time.time() - self.t0:9.4f}] MASTER {text}", file=sys.stderr, flush=True)

    # -- receive -----------------------------------------------------------------------------
    def receive(self, frame: can.Message, now: float) -> bool:
        """Check and take one frame; True for a good PLANT_SENSORS (time for a control step)."""
        m = self.rx.get(frame.arbitration_id)
        if m is None or frame.is_extended_id or frame.is_error_frame:
            return False  # not ours (udp_multicast also hands us back our own frames)
        ok = len(frame.data) == m.length and frame_crc(m.frame_id, frame.data) == frame.data[-1]
        if ok:
            sig = m.decode(frame.data, decode_choices=False)
            last, self.rx_counter[m.name] = self.rx_counter.get(m.name), sig["Counter"]
            # E2E profile 1: +1..3 is good; 0 a repeat; more is out of sequence (resync on it)
            ok = last is None or 1 <= (sig["Counter"] - last) % 16 <= 3
        self.score[m.name] = self.score[m.name] + 4 if not ok else max(0, self.score[m.name] - 1)
        if not ok:
            return False
        self.last_rx[m.name] = now
        if m.name == SENSORS:
            self.sample = (accel_si(sig["AccelFwd"]), accel_si(sig["AccelUp"]),
                           gyro_si(sig["Gyro"]), handlebar_si(sig["Handlebar"]))
            return True
        side = m.name[6]
        self.wheel[side], self.motor_faults[side] = sig["WheelSpeed"], sig["Faults"]
        return False

    # -- state machine -----------------------------------------------------------------------
    def go(self, state, why, fault=None):
        names = {v: k for k, v in self.S.items()}
        self.log(f"{names[self.state]} -> {names[self.S[state]]}: {why}")
        self.state = self.S[state]
        if fault:
            self.fault = self.F[fault]
            self.send("EMERGENCY", FaultCode=self.fault, MasterState=self.state)  # at once

    def supervise(self, now):
        if self.state == self.S["FAULT"]:
            return
        fresh = all(t is not None and now - t <= self.timeout[n] for n, t in self.last_rx.items())
        if self.state == self.S["BOOT"]:  # a board's first frame may come a second before its
            if fresh:                     # next ones (hand-started nodes align their start)
                self.go("CALIBRATE", f"{SENSORS} and both motor statuses received; "
                                     f"holding still for {CAL_S:g} s")
            return
        if self.state == self.S["CALIBRATE"]:
            if not fresh:  # no torque yet, nothing to protect: start again
                self.cal.clear()
                self.go("BOOT", "a supervised frame went missing; calibration restarted")
            return
        silent = now - self.last_rx[SENSORS]
        if silent > LOSS_FAULT_S:
            return self.go("FAULT", f"SENSOR_TIMEOUT: no {SENSORS} for {silent * 1e3:.0f} ms",
                           "SENSOR_TIMEOUT")
        self.warn(0x01, silent > self.timeout[SENSORS], f"no {SENSORS} for {silent * 1e3:.0f} ms")
        if self.torque_off != (silent > LOSS_TORQUE_OFF_S):
            self.torque_off = not self.torque_off
            self.log("sensor loss: torque off" if self.torque_off else "sensors back: torque on")
        for name in STATUS:
            if now - self.last_rx[name] > self.timeout[name]:
                return self.go("FAULT", f"MOTOR_TIMEOUT: no {name} for "
                                        f"{(now - self.last_rx[name]) * 1e3:.0f} ms", "MOTOR_TIMEOUT")
        for name, score in self.score.items():
            if score >= self.score_limit[name]:
                return self.go("FAULT", f"BAD_FRAMES: {name} score {score}", "BAD_FRAMES")
        self.warn(0x02, any(self.score.values()), "frames are being rejected")
        for side, bits in self.motor_faults.items():
            if bits & MOTOR_FAULT_MASK:
                return self.go("FAULT", f"MOTOR_FAULT: MOTOR_{side}_STATUS Faults 0x{bits:X}",
                               "MOTOR_FAULT")

    def warn(self, bit, on, why):
        """MASTER_HMI Warnings (bits in its DBC comment); logged the first time only."""
        if on and not self.warnings & bit and not self.warned & bit:
            self.warned |= bit
            name = {0x01: "SENSOR_LOSS", 0x02: "FRAMES_REJECTED"}[bit]
            self.log(f"warning {name}: {why} (further ones on the HMI only)")
        self.warnings = self.warnings | bit if on else self.warnings & ~bit

    # -- control -----------------------------------------------------------------------------
    def tick(self, now, fresh: bool):
        """One control period: supervise, estimate, control, send the torque commands."""
        self.supervise(now)
        c_l = c_r = 0.0
        if self.state == self.S["CALIBRATE"] and fresh:
            self.calibrate()
        elif self.state == self.S["BALANCE"]:
            c_l, c_r = self.balance(fresh)
            if not (math.isfinite(c_l) and math.isfinite(c_r)):
                self.go("FAULT", f"NON_FINITE: C_L {c_l}, C_R {c_r}", "NON_FINITE")
            elif abs(self.theta) > TILT_LIMIT:
                self.go("FAULT", f"TILT_LIMIT: pitch {self.theta:+.3f} rad beyond "
                                 f"+/-{TILT_LIMIT} rad", "TILT_LIMIT")
        on = self.state == self.S["BALANCE"] and not self.torque_off
        c_l, c_r = (c_l, c_r) if on else (0.0, 0.0)
        self.send("MASTER_TORQUE_CMD_L", TorqueCmd=c_l, Enable=int(on))
        self.send("MASTER_TORQUE_CMD_R", TorqueCmd=c_r, Enable=int(on))
        self.ticks += 1
        if self.ticks % max(1, round(self.cycle("MASTER_TELEMETRY") / self.dt)) == 0:
            self.send("MASTER_TELEMETRY", ThetaHat=self.theta, ThetaDotHat=self.rate, G1Hat=0.0,
                      TauHat=0.0)  # no adaptive estimates in this law
        if self.ticks % max(1, round(self.cycle("MASTER_YAW_TELEMETRY") / self.dt)) == 0:
            self.send("MASTER_YAW_TELEMETRY", Yaw=self.delta, YawRef=self.handlebar,
                      YawRate=self.yaw_rate)

    def calibrate(self):
        assert self.sample is not None  # called on a fresh sample only
        f_fwd, f_up, gyro, _ = self.sample
        if abs(gyro) > CAL_MAX_RATE:
            return self.go("FAULT", f"CALIBRATION_MOVED: gyro {gyro:+.3f} rad/s while held still",
                           "CALIBRATION_MOVED")
        self.cal.append((gyro, math.atan2(-f_fwd, f_up)))
        # Held still, the accelerometer feels gravity only: its mean tilt is the start angle.
        self.theta = sum(t for _, t in self.cal) / len(self.cal)
        if len(self.cal) >= round(CAL_S / self.dt):
            self.gyro_offset = sum(g for g, _ in self.cal) / len(self.cal)
            self.go("BALANCE", f"gyro offset {self.gyro_offset:+.5f} rad/s, pitch "
                               f"{math.degrees(self.theta):+.2f} deg; torque enabled")

    def balance(self, fresh: bool):
        dt, wl, wr = self.dt, self.wheel["L"], self.wheel["R"]
        if fresh:
            assert self.sample is not None
            f_fwd, f_up, gyro, self.handlebar = self.sample
            rate = gyro - self.gyro_offset
            # The accelerometer feels x'' and the IMU's own h*theta'' and h*theta'^2 too (spec
            # section 8): with the wheels' speed and the gyro, take them out before the tilt.
            v = R * (0.5 * (wl + wr) + rate)
            if self.v_prev is not None:
                k = dt / (TAU_ACC + dt)
                self.a_x += k * ((v - self.v_prev) / dt - self.a_x)
                self.theta_dd += k * ((rate - self.rate_prev) / dt - self.theta_dd)
            self.v_prev, self.rate_prev = v, rate
            s, c = math.sin(self.theta), math.cos(self.theta)
            tilt = math.atan2(-(f_fwd - self.a_x * c - IMU_H * self.theta_dd),
                              f_up - self.a_x * s + IMU_H * rate * rate)
            alpha = TAU_CF / (TAU_CF + dt)  # complementary filter: gyro-integrated, tilt-corrected
            self.theta = alpha * (self.theta + rate * dt) + (1 - alpha) * tilt
            self.rate = rate
        else:  # no sample this period: predict on the last rate
            self.theta += self.rate * dt
        yaw_rate = R * (wl - wr) / D  # the body's pitch rate is common to both wheels: cancels
        self.delta += 0.5 * (self.yaw_rate + yaw_rate) * dt
        self.yaw_rate = yaw_rate
        if self.torque_off:  # derivatives across a gap with no torque are meaningless
            self.v_prev = None
            self.a_x = self.theta_dd = 0.0
            return 0.0, 0.0
        c_theta = KP * self.theta + KD * self.rate
        # yaw reference = the handlebar angle (gain 1, as our firmware: the paper's pot -> yaw)
        c_delta = -(KP_YAW * (self.delta - self.handlebar) + KD_YAW * yaw_rate)
        room = max(0.0, 2 * TORQUE_LIMIT - abs(c_theta))  # balance first: yaw gets what is left
        c_delta = clamp(c_delta, room)
        return (clamp(0.5 * (c_theta + c_delta), TORQUE_LIMIT),
                clamp(0.5 * (c_theta - c_delta), TORQUE_LIMIT))

    def slow_frames(self):
        """Every 100 ms (the DBC's cycle times), from the very start."""
        self.send("MASTER_HEARTBEAT", NodeState=self.state, AliveCounter=self.alive)
        self.alive = (self.alive + 1) % 256
        speed = R * (0.5 * (self.wheel["L"] + self.wheel["R"]) + self.rate)
        self.send("MASTER_HMI", Speed=speed, Pitch=math.degrees(self.theta), State=self.state,
                  FaultCode=self.fault, Warnings=self.warnings)
        if self.state == self.S["FAULT"]:
            self.send("EMERGENCY", FaultCode=self.fault, MasterState=self.state)

    def run(self, stop):
        # One clock, the wall clock: the kernel stamps each received frame with it. A step is
        # timed by its sample's stamp, so after a stall of this process the queued frames are
        # judged by when they came, not by when we got round to them.
        slow_s = self.msgs["MASTER_HEARTBEAT"].cycle_time / 1000
        next_slow, deadline = time.time(), math.inf
        while not stop:
            now = time.time()
            if now >= next_slow:
                self.slow_frames()
                next_slow = max(next_slow + slow_s, now)
            frame = self.bus.recv(max(0.0, min(next_slow, deadline) - now))
            if frame is not None:
                stamp = frame.timestamp or time.time()
                if self.receive(frame, stamp):  # this period's sample: step now
                    self.tick(stamp, fresh=True)
                    deadline = stamp + 1.5 * self.dt
            elif time.time() >= deadline:  # nothing queued and the sample half a period late:
                now = time.time()          # step on our own clock (no catch-up burst after a stall)
                self.tick(now, fresh=False)
                deadline = now + self.dt
        for _ in range(3):  # leave the wheels without torque, and say so
            self.send("MASTER_TORQUE_CMD_L", TorqueCmd=0.0, Enable=0)
            self.send("MASTER_TORQUE_CMD_R", TorqueCmd=0.0, Enable=0)
            time.sleep(self.dt)


def open_bus(args, parser) -> tuple[can.BusABC, str]:
    kwargs: dict[str, Any]  # the interface's own, as python-can takes them
    if args.bus:
        kind, _, rest = args.bus.partition(":")
        udp = re.fullmatch(r"\[([^\]]+)\]:(\d+)", rest)
        if kind == "socketcan" and rest:
            interface, channel, kwargs = "socketcan", rest, {}
        elif kind == "udp_multicast" and udp:
            interface, channel, kwargs = "udp_multicast", udp[1], {"port": int(udp[2])}
        else:
            parser.error(f"--bus {args.bus!r}: write socketcan:IFACE or udp_multicast:[GROUP]:PORT")
    elif getattr(args, "interface", None):  # python-can leaves unset options out of the namespace
        interface, channel = args.interface, getattr(args, "channel", None)
        kwargs = dict(getattr(args, "bus_kwargs", None) or {})
    else:
        parser.error("give --bus SPEC (or python-can's -i/--interface and -c/--channel)")
    if interface == "udp_multicast":  # only interface-local groups: their traffic never leaves the host
        try:
            ok = ipaddress.ip_address(channel or "") in ipaddress.ip_network("ff01::/16")
        except ValueError:
            ok = False
        if not ok:
            sys.exit(f"udp_multicast group {channel or '(none given)'} refused: only ff01::/16 "
                     "(interface-local) groups may be used")
    # No can_filters: python-can filters udp_multicast in software, and then recv(0) returns
    # None on a frame it filtered out although more are queued; we skip other IDs ourselves.
    try:
        bus = (can.Bus(interface=interface, channel=channel, **kwargs) if args.bus
               else can.cli.create_bus_from_namespace(args))
    except (OSError, can.CanError, ValueError, ImportError, argparse.ArgumentError) as exc:
        sys.exit(f"{interface}:{channel}: cannot open the bus ({exc.__cause__ or exc})")
    if interface == "udp_multicast":
        # Linux lets a socket bound to a port hear every group joined on the host at that port
        # (IPV6_MULTICAST_ALL, 29): off, so other runs on the same port are not heard.
        with socket.socket(fileno=os.dup(bus.fileno())) as sock:
            for level, opt, value in ((socket.IPPROTO_IPV6, 29, 0),
                                      (socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)):
                try:
                    sock.setsockopt(level, opt, value)
                except OSError:
                    pass
    return bus, f"{interface}:{channel}" + "".join(f" {k}={v}" for k, v in kwargs.items())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--bus", help="socketcan:IFACE or udp_multicast:[GROUP]:PORT (GROUP in ff01::/16)")
    parser.add_argument("--dbc", type=Path,
                        default=Path(__file__).resolve().parent.parent / "can_dbc" / "escooter.dbc")
    parser.add_argument("--rate", type=float, default=500.0, help="control rate, Hz (default 500)")
    parser.add_argument("--rt-priority", type=int, default=RT_PRIORITY, metavar="N",
                        help="SCHED_FIFO priority taken once set up, where permitted "
                             f"(default {RT_PRIORITY}; 0: stay at normal priority)")
    can.cli.add_bus_arguments(parser)  # python-can's own -i/-c/-b/--bus-kwargs
    args = parser.parse_args()
    stop = []  # Ctrl-C, SIGTERM: leave the loop, command zero torque, close the bus, exit 0
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(1))
    if not args.dbc.is_file():
        print(f'{args.dbc}: no such DBC; pass --dbc "$(escooter-sil dbc --path)"', file=sys.stderr)
        return 2
    if not 100 <= args.rate <= 1000:
        parser.error("--rate must be in 100..1000 Hz")
    assert frame_crc(0x080, bytes.fromhex("004897F505800500")) == 0x68  # the contract's example
    db = cantools.database.load_file(args.dbc)
    bus, where = open_bus(args, parser)
    master = Master(bus, db, args.rate)
    gc.collect()
    gc.freeze()  # what exists now is never collected: shorter GC pauses in the loop
    # Real-time priority where permitted (beside boards under SCHED_FIFO, a busy host starves a
    # normal process), and only now that the set-up is done: imports, the DBC and the first
    # collection at SCHED_FIFO would compete with the emulated boards before the ride begins.
    try:
        if args.rt_priority:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.rt_priority))
        sched = f"SCHED_FIFO {args.rt_priority}" if args.rt_priority else "normal scheduling"
    except (AttributeError, OSError) as exc:
        sched = f"normal scheduling ({getattr(exc, 'strerror', None) or exc})"
    print(f"external master: bus {where}, {args.rate:g} Hz (period {1e3 / args.rate:g} ms), "
          f"{sched}, dbc {args.dbc}", file=sys.stderr, flush=True)
    try:
        master.run(stop)
    finally:
        bus.shutdown()
    master.log("stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
