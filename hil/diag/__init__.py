"""The tester: udsoncan's client on the boards' buses, in lockstep and in real time.

The ECUs it asks, by command-line name and DBC node (the boards that answer diagnostics: the
plant is the world, not an ECU; ``hil.scenarios.schema`` takes its choices from here), and the
tester's own node name (its journal, its controller on lockstep's modelled bus).
"""

ECU_NAMES = {"master": "MASTER", "motor-left": "MOTOR_L", "motor-right": "MOTOR_R", "hmi": "HMI"}
TESTER = "tester"
