"""The tester: udsoncan's client on the boards' buses, in lockstep and in real time."""
