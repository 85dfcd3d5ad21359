"""Real-time loop latency and deadline misses on udp_multicast, at 500 Hz and 1 kHz.

    python -m hil.bench.realtime_latency [--rates 500 1000] [--duration 10]

For each rate it runs `escooter-sil run` (five board processes) on a fresh interface-local
ff01:: group and reads the recorded bus.log: the latency is from a PLANT_SENSORS frame to the
first MOTOR_L_STATUS that follows the first torque command after it, i.e. the plant's view of
sensor -> master -> motor -> status. Timestamps are the kernel receive times of the recorder's
socket, which sees every frame when the boards do. Deadline misses come from the nodes' reports.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import can
import numpy as np

import can_dbc
from hil.transport.spec import default_udp_spec


def loop_latencies(log: Path, db) -> np.ndarray:
    ids = {n: db.get_message_by_name(n).frame_id
           for n in ("PLANT_SENSORS", "MASTER_TORQUE_CMD_L", "MOTOR_L_STATUS")}
    out, sensor_t, cmd_seen = [], None, False
    with can.LogReader(str(log)) as reader:
        for msg in reader:
            if msg.arbitration_id == ids["PLANT_SENSORS"]:
                if sensor_t is None:
                    sensor_t, cmd_seen = msg.timestamp, False
            elif msg.arbitration_id == ids["MASTER_TORQUE_CMD_L"] and sensor_t is not None:
                cmd_seen = True
            elif msg.arbitration_id == ids["MOTOR_L_STATUS"] and cmd_seen and sensor_t is not None:
                out.append(msg.timestamp - sensor_t)
                sensor_t, cmd_seen = None, False
    return np.array(out)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", type=float, nargs="+", default=[500.0, 1000.0],
                    help="control rates in Hz (default 500 1000)")
    ap.add_argument("--duration", type=float, default=10.0, help="seconds per run (default 10)")
    args = ap.parse_args(argv)
    db = can_dbc.default_database()
    print(f"{'rate':>6} {'latency p50':>12} {'p99':>8} {'max':>8}   deadline misses per 10 000 periods")
    for rate in args.rates:
        bus = str(default_udp_spec(fresh=True))
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "run"
            res = subprocess.run([sys.executable, "-m", "hil.cli.main", "run", "--scenario",
                                  "rest_10s", "--duration", str(args.duration), "--rate", str(rate),
                                  "--bus", bus, "--out", str(out)], capture_output=True, text=True)
            if not (out / "summary.json").exists():  # the run never got to its summary
                last = (res.stderr.strip().splitlines() or ["no output"])[-1]
                print(f"{rate:>5g}  no figures: the run ended with exit {res.returncode} ({last})")
                continue
            summary = json.loads((out / "summary.json").read_text())
            lat = loop_latencies(out / "bus.log", db) * 1e3
            misses = {n: json.loads((out / f"node-{n}.json").read_text())["misses_per_10k"]
                      for n in ("plant", "master", "motor-left", "motor-right")}
        print(f"{rate:>5g}  {np.percentile(lat, 50):>9.3f} ms {np.percentile(lat, 99):>5.3f} ms "
              f"{lat.max():>5.3f} ms   " + "  ".join(f"{k} {v}" for k, v in misses.items())
              + f"   ({len(lat)} loops, period {1e3 / rate:g} ms, verdict {summary['verdict']})")


if __name__ == "__main__":
    main()
