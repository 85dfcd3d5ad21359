"""Wall time per 500 Hz control period of plant step + sensors + Kalman + controller.

This is the budget that decides how much faster than real time the lockstep mode can run. The
plant advances as the lockstep's plant board does: through the hub motors, with the slaves'
setpoints arriving half-way through each period (two RK4 sub-steps), and samples the master's
four channels and both motor slaves' three.
Prints medians over repeats (these machines are shared and noisy: compare ratios within a run).

    python -m hil.bench.control_period [--rate 500] [--periods 5000] [--repeats 7]
"""

from __future__ import annotations

import argparse
import statistics
import time

from firmware.app.balance import BalanceController
from firmware.app.pitch_estimator import PitchEstimator
from firmware.config import MasterConfig
from plant.drivetrain import SIDES, Drivetrain, HubMotorParams
from plant.dynamics import wheel_speeds
from plant.integrator import Plant
from plant.params import ScooterParams
from plant.sensors import SensorSuite

PARTS = ("plant", "sensors", "kalman", "controller", "all")


def measure(rate: float = 500.0, periods: int = 5000, repeats: int = 7) -> dict[str, float]:
    """Median wall time per control period of each part, in us (keys ``PARTS``)."""
    cfg = MasterConfig(control_rate_hz=rate)
    dt = cfg.period_s
    params = ScooterParams()
    motor = HubMotorParams()

    def make():
        return (Plant(params, (0.02, 0, 0, 0, 0, 0)), Drivetrain(motor), SensorSuite(seed=1),
                PitchEstimator(dt, cfg.kalman), BalanceController(cfg))

    def one_repeat() -> dict[str, float]:
        """Run the closed loop (so the plant stays up) and time each part of every period."""
        plant, drivetrain, suite, est, ctl = make()
        u, clock = (0.0, 0.0), time.perf_counter
        spent = dict.fromkeys(PARTS, 0.0)
        for k in range(periods):
            t0 = clock()
            for side, torque in zip(SIDES, u):  # the slaves' setpoints, half-way through
                drivetrain.command(side, (k + 0.5) * dt, torque / motor.torque_constant, True)
            drivetrain.advance(plant, (k + 1) * dt)
            t1 = clock()
            raw = suite.sample(plant.x, plant.derivative(drivetrain.torques), 0.0)
            for speed, side in zip(wheel_speeds(plant.x, params), SIDES):
                stage = drivetrain.motors[side]
                suite.motor_sample(speed, stage.current_a, stage.temperature_c)
            t2 = clock()
            th, th_dot = est.step(dt, raw.accel_fwd * 1e-3, 9.8, plant.x[1], 0.0)
            t3 = clock()
            cmd = ctl.step(dt, plant.x[0], plant.x[1], 0.0, 0.0)
            u = (cmd.c_left, cmd.c_right)
            t4 = clock()
            for part, a, b in (("plant", t0, t1), ("sensors", t1, t2), ("kalman", t2, t3),
                               ("controller", t3, t4), ("all", t0, t4)):
                spent[part] += b - a
        assert not plant.fall.fell
        return {k: v / periods * 1e6 for k, v in spent.items()}

    runs = [one_repeat() for _ in range(repeats)]
    return {p: statistics.median(r[p] for r in runs) for p in PARTS}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=500.0, help="control rate in Hz (default 500)")
    ap.add_argument("--periods", type=int, default=5000, help="periods per repeat (default 5000)")
    ap.add_argument("--repeats", type=int, default=7, help="repeats, median reported (default 7)")
    args = ap.parse_args(argv)
    dt = 1.0 / args.rate
    print(f"control period {dt * 1e3:.3f} ms at {args.rate:g} Hz; plant through the hub motors, "
          f"setpoints at half period; median of {args.repeats} x {args.periods} periods")
    print(f"{'part':<12}{'us/period':>12}{'share':>8}")
    results = measure(args.rate, args.periods, args.repeats)
    for part, us in results.items():
        print(f"{part:<12}{us:>12.1f}{us / results['all']:>8.0%}")
    print(f"budget: one period of simulated time costs {results['all'] * 1e-6 / dt:.3f} s of wall "
          f"time per simulated s -> at most {dt * 1e6 / results['all']:.0f}x real time before "
          "boards and CAN")


if __name__ == "__main__":
    main()
