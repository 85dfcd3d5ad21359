"""Why the master rode rougher than a plain PD: each candidate cause switched off in turn.

Every variant rides the default scenario and push_recovery in lockstep (through CAN, the
firmware as shipped but for the one change named), over seeds 0-2, and prints medians:

- pitch RMS on the default ride (deg), its pitch estimate's error (theta_hat - theta, RMS deg)
  and the pitch spectrum's peak (0.5-5 Hz, after the release): a ringing loop's frequency, or
  where it does not ring, the ride's own (the rider's lean and turns, about 0.7 Hz);
- push_recovery's settling after the push (s; "never": not within the ride) and torque RMS
  per wheel on the default ride (N m, what heats the motors).

The variants start from the defaults before this bench (the paper's R = 0.03, a 20 ms
acceleration-compensation filter) and change one thing each: the law (pd, lqr), the
adaptation frozen, the accelerometer's or the gyro's noise off, then the filter's R and the
compensation filter, which are what the firmware's defaults became (docs/model.md). One
variant gives the accelerometer the paper's simulation model (gravity only): what the ride is
without the acceleration error the compensation has to remove.

    python -m hil.bench.rough_ride [--seeds 3]
"""

from __future__ import annotations

import argparse
import math
import statistics
import tempfile
from pathlib import Path

import numpy as np

from hil import api
from hil import scenarios as scenario_mod

BEFORE = {("controller", "r"): 0.03, ("controller", "accel_comp_filter_s"): 0.02}
FROZEN = {("controller", "k4"): 1e-9, ("controller", "k5"): -1e-9}  # no adaptation to speak of
VARIANTS: dict[str, dict] = {  # (a label twice would keep one row: dict keys)
    "before: adaptive backstepping, R = 0.03, filter 20 ms": BEFORE,
    "  law: pd (its linearisation)": {**BEFORE, ("controller", "law"): "pd"},
    "  law: lqr (Bryson's weights)": {**BEFORE, ("controller", "law"): "lqr"},
    "  adaptation frozen (k4, k5 ~ 0)": {**BEFORE, **FROZEN},
    "  accelerometer noise off": {**BEFORE, ("sensors", "accel_noise_g"): 0.0},
    "  gyro noise off": {**BEFORE, ("sensors", "gyro_noise_rad_s"): 0.0},
    "  acceleration compensation off": {**BEFORE, ("controller", "accel_compensation"): False},
    "  accelerometer feels gravity only (no acceleration error)":
        {**BEFORE, ("sensors", "accel_model"): "gravity", ("controller", "accel_compensation"): False},
    "R = 10, filter 20 ms": {("controller", "accel_comp_filter_s"): 0.02},
    "R = 10, filter 10 ms (default)": {},
    "  law: pd": {("controller", "law"): "pd"},
    "  law: lqr": {("controller", "law"): "lqr"},
}


def ride(scenario: str, values: dict, seed: int, out: Path) -> api.Result:
    """One lockstep run of a shipped scenario with ``values`` ((section, key): value) set."""
    sc = scenario_mod.load(scenario).with_values(values, "hil.bench.rough_ride")
    return api.run(sc, seed=seed, out=out / scenario, overwrite=True)


def ring_hz(t: np.ndarray, theta: np.ndarray) -> float:
    """The pitch spectrum's peak between 0.5 and 5 Hz, after the release (t > 0.5 s)."""
    keep = t > 0.5
    x = theta[keep] - theta[keep].mean()
    freqs = np.fft.rfftfreq(len(x), float(np.median(np.diff(t[keep]))))
    power = np.abs(np.fft.rfft(x * np.hanning(len(x)))) ** 2
    band = (freqs >= 0.5) & (freqs <= 5.0)
    return float(freqs[band][np.argmax(power[band])])


def figures(values: dict, seeds: list[int], out: Path) -> list[str]:
    rms, est, ring, settle, torque = [], [], [], [], []
    for seed in seeds:
        r = ride("default", values, seed, out)
        s = r.states
        rms.append(r.summary["pitch_rms_deg"])
        est.append(math.degrees(float(np.sqrt(np.mean((s["theta_hat"] - s["theta"]) ** 2)))))
        ring.append(ring_hz(s["t"], s["theta"]))
        torque.append(r.summary["torque_rms_nm"])
        p = ride("push_recovery", values, seed, out).summary["push_recovery_s"]
        settle.append(math.inf if p is None else p)
    push = statistics.median(settle)
    return [f"{statistics.median(rms):.3f}", f"{statistics.median(est):.3f}",
            f"{statistics.median(ring):.2f}", "never" if math.isinf(push) else f"{push:.2f}",
            f"{statistics.median(torque):.2f}"]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3, help="seeds 0 .. N-1 (default 3)")
    args = ap.parse_args(argv)
    seeds = list(range(args.seeds))
    head = ["variant", "pitch RMS deg", "estimate err deg", "spectrum peak Hz", "push settles s",
            "torque RMS N m"]
    rows = []
    with tempfile.TemporaryDirectory(prefix="rough-ride-") as tmp:
        for label, values in VARIANTS.items():
            rows.append([label, *figures(values, seeds, Path(tmp))])
            print(" | ".join(rows[-1]), flush=True)
    print(f"\nmedians over seeds {seeds[0]}-{seeds[-1]}, lockstep:\n")
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for row in rows:
        print("| " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
