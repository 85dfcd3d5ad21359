"""The highest frame rate ``escooter-sil dump`` follows without loss over udp_multicast.

A sender process sends 8-byte frames at a target rate for a few seconds onto a fresh
interface-local ff01:: group; ``dump`` runs as its own process, its lines going to a file, and
stops once the bus has been quiet for a second. Per rate: frames sent and printed, the loss, and
how long dump needed after the last frame to drain its socket backlog. Medians over repeats
(these machines are shared and noisy), compared with classic CAN at 1 Mbit/s.

    python -m hil.bench.dump_rate [--rates 1000 2000 4000 7400 9000 15000 20000 30000] \
        [--seconds 2] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import random
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import can

from hil.canbus.busload import frame_bits
from hil.tools.dump import wait_listening  # the same wait the dump tests use
from hil.transport.spec import fresh_group, open_bus, parse_spec

QUIET_S = 1.0  # dump --timeout: the bus is quiet once the sender is done
FRAME_ID = 0x123


def send(bus_text: str, rate: float, seconds: float) -> dict:
    """Sender mode: frames carry their sequence number; paced against an absolute schedule."""
    total = int(rate * seconds)
    with open_bus(parse_spec(bus_text)) as bus:
        t0 = time.perf_counter()
        i = 0
        while i < total:
            due = min(total, int((time.perf_counter() - t0) * rate) + 1)
            while i < due:
                bus.send(can.Message(arbitration_id=FRAME_ID, data=struct.pack(">Q", i),
                                     is_extended_id=False))
                i += 1
            if i < total:
                ahead = i / rate - (time.perf_counter() - t0)
                if ahead > 0:
                    time.sleep(ahead)
        elapsed = time.perf_counter() - t0
    return {"sent": i, "elapsed": elapsed}


def one_run(rate: float, seconds: float, workdir: Path) -> dict:
    bus = f"udp_multicast:[{fresh_group()}]:{random.randrange(50000, 59999)}"
    out_path = workdir / f"dump-{rate:g}.txt"
    procs = []
    try:
        with open(out_path, "wb") as out:
            dump = subprocess.Popen([sys.executable, "-m", "hil.cli.main", "dump", "--bus", bus,
                                     "--timeout", str(QUIET_S)], stdout=out,
                                    stderr=subprocess.PIPE)
            procs.append(dump)
            wait_listening(dump)
            sender = subprocess.Popen([sys.executable, "-m", "hil.bench.dump_rate", "--send", bus,
                                       str(rate), str(seconds)], stdout=subprocess.PIPE)
            procs.append(sender)
            report = json.loads(sender.communicate(timeout=seconds * 10 + 30)[0])
            sender_done = time.monotonic()
            dump.wait(timeout=seconds * 20 + 60)
            drain = max(0.0, time.monotonic() - sender_done - QUIET_S)
        with open(out_path, "rb") as f:
            received = sum(1 for _ in f)
    finally:
        for p in procs:  # reap by PID, whatever happened
            if p.poll() is None:
                p.kill()
            p.wait(timeout=10)
            if p.stderr is not None:
                p.stderr.close()
    sent = report["sent"]
    return {"sent": sent, "received": received, "send_rate": sent / report["elapsed"],
            "loss": 100.0 * (sent - received) / sent if sent else 0.0, "drain": drain}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", type=float, nargs="+",
                    default=[1000, 2000, 4000, 7400, 9000, 15000, 20000, 30000],
                    help="target rates in frames/s (default: 1000 ... 30000)")
    ap.add_argument("--seconds", type=float, default=2.0, help="sending time per run (default 2)")
    ap.add_argument("--repeats", type=int, default=3, help="runs per rate, median reported (default 3)")
    ap.add_argument("--send", nargs=3, metavar=("BUS", "RATE", "SECONDS"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.send:
        print(json.dumps(send(args.send[0], float(args.send[1]), float(args.send[2]))))
        return

    worst, best = (1e6 / frame_bits(8, ws) for ws in (True, False))
    lossless = measure(args.rates, args.seconds, args.repeats, report=True)
    print()
    if lossless:
        print(f"highest rate followed without loss in every run: {lossless:.0f} frames/s")
    else:
        print("no rate was followed without loss in every run")
    print(f"classic CAN at 1 Mbit/s carries {worst:.0f} 8-byte frames/s with worst-case bit "
          f"stuffing, {best:.0f} without (hil.canbus.busload.frame_bits)")


def measure(rates, seconds: float, repeats: int, report: bool = False) -> float | None:
    """The highest send rate (frames/s, median of the repeats) at which no run lost a frame;
    ``report`` prints the table row of every rate."""
    if report:
        print(f"dump over udp_multicast (ff01::), 8-byte frames, {seconds:g} s per run, "
              f"median of {repeats} runs")
        print(f"{'target/s':>9} {'sent/s':>8} {'sent':>7} {'printed':>8} {'loss %':>7} "
              f"{'max loss %':>10} {'drain s':>8}")
    lossless = None
    with tempfile.TemporaryDirectory(prefix="dump-rate-") as tmp:
        for rate in rates:
            runs = [one_run(rate, seconds, Path(tmp)) for _ in range(repeats)]
            med = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
            max_loss = max(r["loss"] for r in runs)
            if report:
                print(f"{rate:>9.0f} {med['send_rate']:>8.0f} {med['sent']:>7.0f} "
                      f"{med['received']:>8.0f} {med['loss']:>7.2f} {max_loss:>10.2f} "
                      f"{med['drain']:>8.2f}", flush=True)
            if max_loss == 0:
                lossless = max(lossless or 0, med["send_rate"])
    return lossless


if __name__ == "__main__":
    main()
