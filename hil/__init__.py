"""Harness around the boards: scenarios, lockstep and real-time runners, transports, CLI."""

# The version, in one place: setuptools reads it for the wheel, `escooter-sil --version` prints
# it. Nothing else here: the pytest plugin and the CLI import hil, and must stay cheap.
__version__ = "0.2.0"
