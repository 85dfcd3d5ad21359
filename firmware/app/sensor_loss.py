"""What the master does while PLANT_SENSORS is silent: its sensor-loss reaction, a build-time choice.

Each strategy uses only what the firmware measures (when the last sample came, the last sample,
its own estimate), no model of the scooter. They differ in what they do between the message's
timeout and the permanent-loss limit:

- ``predict``: balance on the Kalman filter's prediction (the last gyro rate held, no
  accelerometer correction);
- ``hold``: balance on the estimate of the last sample, held (the filter predicts underneath);
- ``torque_off``: balance on the prediction for ``predict_s``, then cut the torque (Enable = 0:
  the wheels coast), and balance again when a sample comes;
- ``latch``: ``predict`` whose limit is short (5 timeouts): any gap longer is a FAULT.

Before the timeout a missing sample is a lost frame and every strategy predicts. A sample that
comes back within the limit ends the loss and the balance goes on without a latch: the
accelerometer's compensation restarts its derivatives from that sample (one taken across the
gap would be the mean of another motion), and after ``torque_off`` the filter's angle variance
is reopened to its power-up value, so the samples set the angle again (the prediction made
with the torque off is worthless). Past ``limit_s`` without a sample, whatever the strategy,
the loss is permanent: FAULT SENSOR_TIMEOUT, torque off, EMERGENCY. ``limit_s`` is at most
``MAX_LIMIT_S``, so that FAULT comes within 0.5 s of the last sample at any control rate.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

STRATEGIES = ("predict", "hold", "torque_off", "latch")
LATCH_TIMEOUTS = 5  # the latch's limit: 5 sensor timeouts (100 ms at 500 Hz)
MAX_LIMIT_S = 0.45  # + one period (10 ms at the slowest 100 Hz): FAULT within 0.5 s


class Action(Enum):
    """What the master does this period about a missing sample."""

    PREDICT = "predict"
    HOLD = "hold"
    TORQUE_OFF = "torque off"
    FAULT = "fault"


@dataclass(frozen=True)
class SensorLossConfig:
    strategy: str = "torque_off"
    limit_s: float | None = None  # permanent loss after this long; None: the strategy's default
    predict_s: float = 0.1  # torque_off: prediction before the torque goes off

    def __post_init__(self) -> None:
        if self.strategy not in STRATEGIES:
            raise ValueError(f"sensor-loss strategy must be one of {', '.join(STRATEGIES)}")
        if self.limit_s is not None and not 0 < self.limit_s <= MAX_LIMIT_S:
            raise ValueError(f"sensor-loss limit_s must be in (0, {MAX_LIMIT_S:g}] s")
        if not 0 <= self.predict_s <= MAX_LIMIT_S:
            raise ValueError(f"sensor-loss predict_s must be in [0, {MAX_LIMIT_S:g}] s")

    def limit(self, timeout_s: float) -> float:
        """Silence that makes the loss permanent, given the message's timeout."""
        if self.limit_s is not None:
            return self.limit_s
        if self.strategy == "latch":  # at 100 Hz 5 timeouts are 500 ms: held to the guarantee
            return min(LATCH_TIMEOUTS * timeout_s, MAX_LIMIT_S)
        return MAX_LIMIT_S

    def action(self, silent_s: float, timeout_s: float) -> Action:
        """The reaction to ``silent_s`` without a sample (past the timeout)."""
        if silent_s > self.limit(timeout_s) + 1e-9:
            return Action.FAULT
        if self.strategy == "hold":
            return Action.HOLD
        if self.strategy == "torque_off" and silent_s > self.predict_s + 1e-9:
            return Action.TORQUE_OFF
        return Action.PREDICT

    def describe(self, timeout_s: float) -> str:
        """For the debug port: ``torque_off (prediction 100 ms, then torque off; FAULT after 450 ms)``."""
        limit = f"FAULT after {self.limit(timeout_s) * 1e3:.0f} ms"
        what = {"predict": "balancing on prediction", "hold": "balancing on the last estimate, held",
                "latch": "balancing on prediction",
                "torque_off": f"prediction for {self.predict_s * 1e3:.0f} ms, then torque off"}
        return f"{what[self.strategy]}; {limit}"
