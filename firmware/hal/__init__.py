"""Emulated peripherals of the dsPIC boards (ADC calibration, CAN port, clock, motor drive)."""
