"""Pitch and yaw torques -> wheel torques (equations.md section 5), saturated to the motors' limit."""

from __future__ import annotations


def split_torque(c_theta: float, c_delta: float, limit_nm: float) -> tuple[float, float, bool]:
    """C_L = (C_th + C_d)/2, C_R = (C_th - C_d)/2, each clipped to +/-limit_nm.

    Returns (C_L, C_R, saturated).
    """
    c_l = 0.5 * (c_theta + c_delta)
    c_r = 0.5 * (c_theta - c_delta)
    sat = abs(c_l) > limit_nm or abs(c_r) > limit_nm
    if sat:
        c_l = max(-limit_nm, min(limit_nm, c_l))
        c_r = max(-limit_nm, min(limit_nm, c_r))
    return c_l, c_r, sat
