"""The physical world the boards live in: rigid-body dynamics, sensors, the ADC front end.

Data path: ``dynamics.f`` (equations of motion) -> ``integrator.Plant`` (RK4 per control period)
-> ``sensors.SensorSuite`` (truth -> volts -> 12-bit ADC counts).
"""
