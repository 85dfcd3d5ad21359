"""Build-time configuration of the master firmware: rates, tunings, vehicle constants.

Vehicle constants are what the firmware is built with (nominal scooter of Table 1, no rider),
not the plant's truth: the adaptive controller is meant to cope with the difference.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from firmware.app.kalman import FIRMWARE_TUNING, KalmanTuning
from firmware.app.laws import LawSpec, PitchModel
from firmware.app.laws.backstepping import BacksteppingGains
from firmware.app.sensor_loss import SensorLossConfig
from firmware.app.yaw_pd import YawTuning

CONTROL_RATE_RANGE_HZ = (100.0, 1000.0)
DEFAULT_CONTROL_RATE_HZ = 500.0
CALIBRATION_S_RANGE = (0.05, 10.0)  # gyro offset averaging while held

# Nominal vehicle (paper Table 1, no rider): the datasheet the firmware is built with.
WHEEL_RADIUS_M = 0.2  # R
TRACK_WIDTH_M = 0.6  # D
WHEEL_MASS_KG = 7.0  # M_W
BODY_MASS_KG = 26.0  # M_B
COG_DISTANCE_M = 0.6  # L
GRAVITY_M_S2 = 9.8  # g, as the paper uses it
# Yaw gain of eq. (30), delta'' = C3 C_delta (equations.md section 3).
NOMINAL_C3 = 6.0 / ((9.0 * WHEEL_MASS_KG + BODY_MASS_KG) * WHEEL_RADIUS_M * TRACK_WIDTH_M)


def _riderless_pitch_model() -> PitchModel:
    """The paper's eqs. (23) at theta = 0: A theta'' = B1 + C1 C_theta, B1 ~ 0.75 g (2 M_W + M_B)
    theta / L. A scenario's run is built with its rider's (``hil.scenarios``)."""
    mw, mb, r, length = WHEEL_MASS_KG, BODY_MASS_KG, WHEEL_RADIUS_M, COG_DISTANCE_M
    a0 = (2 * mw + mb) - 0.75 * (mw * r + mb * length) / length
    c1 = -0.75 * ((2 * mw + mb) / (mb * length**2) + 1.0 / (r * length))
    return PitchModel(0.75 * GRAVITY_M_S2 * (2 * mw + mb) / length / a0, c1 / a0)


NOMINAL_PITCH_MODEL = _riderless_pitch_model()


def check_control_rate(rate_hz: float) -> float:
    lo, hi = CONTROL_RATE_RANGE_HZ
    if not (lo <= rate_hz <= hi):
        raise ValueError(f"control rate must be in [{lo:g}, {hi:g}] Hz, got {rate_hz:g}")
    return float(rate_hz)


@dataclass(frozen=True)
class MasterConfig:
    control_rate_hz: float = DEFAULT_CONTROL_RATE_HZ
    kalman: KalmanTuning = FIRMWARE_TUNING
    gains: BacksteppingGains = field(default_factory=BacksteppingGains)
    yaw: YawTuning = field(default_factory=YawTuning)
    torque_limit_nm: float = 50.0  # per wheel, the hub motors' rating
    # Gyro zero-rate offset: averaged over calibration_s while the scooter is held still.
    gyro_calibration: bool = True
    calibration_s: float = 0.5
    # Subtract the axle acceleration (from the wheel speeds) and the IMU's own tangential and
    # centripetal acceleration from the accelerometer before taking its tilt.
    accel_compensation: bool = True
    imu_height_m: float = 0.3
    # Low-pass on the differentiated wheel speed. 10 ms, not 20: the correction came 24 ms late
    # (the filter plus two periods) and its error entered the loop; at 10 ms the default ride's
    # pitch RMS is 0.280 deg instead of 0.300 and push_recovery settles in 0.41 s instead of
    # 0.80, for the same torque RMS (python -m hil.bench.rough_ride, docs/model.md).
    accel_comp_filter_s: float = 0.01
    handlebar_yaw_gain: float = 1.0  # delta_ref = gain * handlebar angle (the paper: pot -> yaw)
    tilt_cutoff_rad: float = 0.5  # beyond this the scooter is down: torque off (FAULT)
    sensor_loss: SensorLossConfig = field(default_factory=SensorLossConfig)  # PLANT_SENSORS silent
    # The control laws (firmware.app.laws): the paper's balance law and yaw PD by default, built
    # from gains and yaw above; any other law from its LawSpec's parameters.
    law: LawSpec = LawSpec("adaptive_backstepping")
    yaw_law: LawSpec = LawSpec("pd")
    pitch_model: PitchModel = NOMINAL_PITCH_MODEL  # the design model a law may be built from

    def __post_init__(self) -> None:
        check_control_rate(self.control_rate_hz)
        if self.torque_limit_nm <= 0:
            raise ValueError("torque_limit_nm must be > 0")
        lo, hi = CALIBRATION_S_RANGE
        if not (lo <= self.calibration_s <= hi):
            raise ValueError(f"calibration_s must be in [{lo:g}, {hi:g}] s")

    @property
    def period_s(self) -> float:
        return 1.0 / self.control_rate_hz
