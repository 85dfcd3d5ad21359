"""Harness around the boards: scenarios, lockstep and real-time runners, transports, CLI."""
