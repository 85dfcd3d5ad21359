"""Board firmware, written like firmware.

- ``hal``: the emulated peripherals: ADC calibration, CAN port, timer/clock, motor power stage.
- ``app``: the control algorithms: Kalman pitch filter, adaptive backstepping, PD yaw, torque split.
- ``boards``: the five boards as periodic tasks on a common base (``boards.base.Board``).
"""
