"""The laws the hot path computes, against numbers worked out by hand from the spec: the
adaptive backstepping law of eq. (61) with its update laws, the CRC that goes on the wire, and
the firmware's yaw gain C3. Each test names the wrong implementation it catches."""

from __future__ import annotations

import pytest

from firmware.app.laws.backstepping import AdaptiveBackstepping, BacksteppingGains
from firmware.config import NOMINAL_C3
from firmware.hal.can_port import CanPort
from firmware.hal.e2e import frame_crc
from plant.params import ScooterParams

DT = 0.002
PAPER_GAINS = BacksteppingGains(k1=15.0, k2=26.4, c1=0.001, k4=0.001, k5=-0.95)


def law_at(theta, theta_dot, z1, tau_hat, g1_hat, ref=(0.0, 0.0, 0.0)):
    law = AdaptiveBackstepping(PAPER_GAINS)
    law.z1, law.tau_hat, law.g1_hat = z1, tau_hat, g1_hat
    c_theta = law.step(DT, theta, theta_dot, *ref)
    return c_theta, law


# Case B: theta = 0.02, theta' = 0.1, z1 = 0.5, tau_hat = 0.01, g1_hat = -1.5, references 0.
#   e1 = -0.02;  alpha = 15(-0.02) + 0.001(0.5) = -0.2995;  e2 = -0.2995 - 0.1 = -0.3995
#   eps = (1 + 0.001 - 225)(-0.02) - 15(0.001)(0.5) + 41.4(-0.3995)
#       = 4.47998 - 0.0075 - 16.5393 = -12.06682
#   C = -1.5 (-12.06682 + 0.01) = 18.08523
#   tau_hat += 0.001 (-0.3995) 0.002 -> 0.009999201
#   g1_hat  += -0.95 (-12.05682)(-0.3995) 0.002 -> -1.509151729
#   z1      += -0.02 (0.002) -> 0.49996
# Case C: theta = -0.03, theta' = 0.2, z1 = -0.2, tau_hat = -0.02, g1_hat = -2.5,
#   theta_ref = 0.01, theta_ref' = 0.05, theta_ref'' = 0.2.
#   e1 = 0.04;  alpha = 0.6 - 0.0002 + 0.05 = 0.6498;  e2 = 0.4498
#   eps = -8.95996 + 0.003 + 18.62172 + 0.2 = 9.86476;  C = -2.5 (9.84476) = -24.6119
#   tau_hat -> -0.0199991004;  g1_hat -> -2.5 - 0.95 (9.84476)(0.4498)(0.002) = -2.508413529
#   z1 -> -0.2 + 0.04 (0.002) = -0.19992
CASES = {
    "B": ((0.02, 0.1, 0.5, 0.01, -1.5, (0.0, 0.0, 0.0)),
          (18.08523, 0.009999201, -1.509151729, 0.49996)),
    "C": ((-0.03, 0.2, -0.2, -0.02, -2.5, (0.01, 0.05, 0.2)),
          (-24.6119, -0.0199991004, -2.508413529, -0.19992)),
}


@pytest.mark.parametrize("case", CASES)
def test_eq_61_and_its_update_laws_against_hand_computed_values(case):
    """Catches: the -k1 c1 z1 term's sign flipped (C off by 0.0225 in case B), tau_hat frozen
    or driven by e1 instead of e2, g1_hat's update without (eps + tau_hat) or e2, z1 not
    integrating e1. The hand values carry 7-10 significant digits: 1e-8 relative."""
    (theta, theta_dot, z1, tau_hat, g1_hat, ref), (c_expect, tau_expect, g1_expect, z1_expect) = CASES[case]
    c_theta, law = law_at(theta, theta_dot, z1, tau_hat, g1_hat, ref)
    assert c_theta == pytest.approx(c_expect, rel=1e-8)
    assert law.tau_hat == pytest.approx(tau_expect, rel=1e-8)
    assert law.g1_hat == pytest.approx(g1_expect, rel=1e-8)
    assert law.z1 == pytest.approx(z1_expect, rel=1e-8)


def test_the_torque_uses_the_estimates_before_their_update():
    """eq. (61) with this period's g1_hat and tau_hat; the dsPIC updates them afterwards."""
    c_first, law = law_at(0.02, 0.1, 0.5, 0.01, -1.5)
    c_again = law.step(DT, 0.02, 0.1)  # same state, estimates now advanced once
    assert c_first == pytest.approx(18.08523, rel=1e-8) and c_again != pytest.approx(c_first, rel=1e-6)


def crc8_sae_j1850_bitwise(data: bytes) -> int:
    """CRC-8/SAE-J1850 from its catalogue entry, bit by bit: width 8, poly 0x1D, init 0xFF,
    refin/refout false, xorout 0xFF (check 0x4B). Written apart from firmware.hal.e2e."""
    crc = 0xFF
    for byte in data:
        for bit in range(7, -1, -1):
            feedback = ((crc >> 7) ^ (byte >> bit)) & 1
            crc = ((crc << 1) & 0xFF) ^ (0x1D if feedback else 0)
    return crc ^ 0xFF


def test_the_independent_crc_has_the_catalogued_check_value():
    assert crc8_sae_j1850_bitwise(b"123456789") == 0x4B


@pytest.mark.parametrize("name,signals", [
    ("MASTER_TORQUE_CMD_L", {"TorqueCmd": -12.5, "Enable": 1}),
    ("MASTER_TORQUE_CMD_R", {"TorqueCmd": 3.25, "Enable": 0}),
    ("MOTOR_L_STATUS", {"TorqueApplied": 4.0, "WheelSpeed": -2.0, "Current": 3.3, "Temperature": 41.0,
                        "Faults": 4}),
])
def test_the_crc_on_the_wire_covers_the_id_and_the_data(name, signals):
    """Catches frame_crc with init 0x00, or over the data only (no ID bytes): the frame a
    board puts on the bus carries CRC-8/SAE-J1850 of ID (2 bytes, big-endian) + data[:-1]."""
    import can_dbc

    db = can_dbc.default_database()
    port = CanPort(db, db.get_message_by_name(name).senders[0])
    for _ in range(3):  # a few counter values
        frame = port.encode(name, dict(signals), 0.0)
        body = frame.arbitration_id.to_bytes(2, "big") + bytes(frame.data[:-1])
        assert frame.data[-1] == crc8_sae_j1850_bitwise(body)
        assert frame_crc(frame.arbitration_id, frame.data) == frame.data[-1]
        # and a frame under another ID with the same data has another CRC
        assert frame_crc(frame.arbitration_id ^ 0x001, frame.data) != frame.data[-1]


def test_the_firmwares_c3_is_the_plants_for_the_nominal_scooter():
    """Catches a C3 built from literals that drifted (+8.5 % passed every test): the master's
    yaw gain is eq. (30)'s C3 of the nominal, riderless scooter the plant defaults to."""
    nominal = ScooterParams()
    assert nominal.rider_mass == 0.0
    assert NOMINAL_C3 == pytest.approx(nominal.C3, rel=1e-12)
