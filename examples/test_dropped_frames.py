"""Fault tests the way a user writes them: the escooter-sil pytest plugin gives the `sil`
fixture; each `sil.run` is a lockstep run of a scenario with fault rules (the grammar of
`escooter-sil run --fault`), and the physics tells whether the scooter stayed up.

    pytest examples/test_dropped_frames.py
"""


def test_scooter_stands_through_ten_percent_sensor_loss(sil):
    result = sil.run("rest_10s", faults=["drop message=PLANT_SENSORS board=master p=0.1"],
                     duration_s=4)
    assert not result.fell
    assert result.max_abs_pitch_deg < 2
    dropped = result.faults[0]
    assert 0.05 < dropped["injected"] / dropped["matched"] < 0.15


def test_losing_the_sensors_for_good_stops_the_motors_with_an_emergency(sil):
    result = sil.run("rest_10s", faults=["drop message=PLANT_SENSORS start_s=1"], duration_s=3)
    emergencies = result.frames("EMERGENCY")
    assert emergencies and emergencies[0]["FaultCode"] == "SENSOR_TIMEOUT"
    assert "FAULT: SENSOR_TIMEOUT" in result.log("master")
    # the master's fault memory, as a tester read it through UDS after the ride
    dtc, = result.dtcs("master")
    assert dtc["name"] == "SENSOR_TIMEOUT" and dtc["confirmed"]
    assert dtc["snapshot"]["ride_time_s"] > 1.0  # after the sensors went


def test_a_silent_left_motor_board_makes_the_master_stop_both_wheels(sil):
    # Bus-off on the left slave: no more MOTOR_L_STATUS. The master's timeout for it is 50 ms;
    # then FAULT, EMERGENCY, and both slaves switch their gates off.
    result = sil.run("rest_10s", faults=["silence board=motor-left start_s=1"], duration_s=2)
    assert result.master_fault == "MOTOR_TIMEOUT"
    late = result.states["t"] > 1.06
    assert (result.states["C_L"][late] == 0).all() and (result.states["C_R"][late] == 0).all()
