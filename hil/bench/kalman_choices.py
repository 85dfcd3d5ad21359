"""The paper's Kalman values vs. the firmware's choices on the physical accelerometer.

Prints the table the README quotes: rest pitch RMS (Fig. 18) and settling from -3 and 2.3 deg
(Fig. 20-21), plant + firmware algorithms coupled directly (no CAN), 500 Hz.

    python -m hil.bench.kalman_choices [--seed 0]
"""

from __future__ import annotations

import argparse
import math
from dataclasses import replace

from firmware.app.kalman import FIRMWARE_TUNING, PAPER_TUNING
from firmware.config import MasterConfig
from hil.evidence.metrics import rms, settle_time
from hil.running.direct import DirectSetup, run_direct
from plant.drivetrain import HubMotorParams
from plant.sensors import SensorConfig

R_PAPER = replace(FIRMWARE_TUNING, r=PAPER_TUNING.r)  # the firmware's Q with the paper's R
CHOICES = {
    "paper Kalman Q=diag(1e-5,0.1), no gyro calibration, no compensation":
        MasterConfig(kalman=PAPER_TUNING, gyro_calibration=False, accel_compensation=False),
    "paper Kalman Q=diag(1e-5,0.1), no compensation":
        MasterConfig(kalman=PAPER_TUNING, accel_compensation=False),
    "gyro offset calibrated + Q=diag(1e-5,1e-6), R=0.03":
        MasterConfig(kalman=R_PAPER, accel_compensation=False),
    "... + acceleration compensation, 20 ms filter (the defaults before)":
        MasterConfig(kalman=R_PAPER, accel_comp_filter_s=0.02),
    "gyro offset calibrated + Q=diag(1e-5,1e-6), R=10":
        MasterConfig(kalman=FIRMWARE_TUNING, accel_compensation=False),
    "... + acceleration compensation, 10 ms filter (default)": MasterConfig(),
}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0, help="sensor noise seed (default 0)")
    args = ap.parse_args(argv)

    def run(cfg, theta0_deg, duration):
        return run_direct(DirectSetup(theta0=math.radians(theta0_deg), duration_s=duration,
                                      sensors=SensorConfig(), motor=HubMotorParams(), master=cfg,
                                      seed=args.seed))

    print(f"{'firmware':<72}{'rest RMS':>10}{'-3 deg':>10}{'2.3 deg':>10}")
    for label, cfg in CHOICES.items():
        rest = run(cfg, 0.0, 10.0)
        cells = [f"{math.degrees(rms(rest['theta'])):.2f} deg" + (" F" if rest.fell else "")]
        for start in (-3.0, 2.3):
            tr = run(cfg, start, 4.0)
            st = settle_time(tr["t"], tr["theta"])
            cells.append("fell" if tr.fell else "never" if st is None else f"{st:.1f} s")
        print(f"{label:<72}" + "".join(f"{c:>10}" for c in cells))


if __name__ == "__main__":
    main()
