"""Driving a real-time run while it goes (``run --watch``'s panel): the rider's inputs as bench
I/O frames on the bus, fault rules added to the run's fault layer, and the ride written back as a
scenario.

- ``bench.BenchRiderNode``: the test bench's rider on the bus: BENCH_RIDER frames on every
  change and every 100 ms (the DBC's cycle), journalled into bus.log like a board's;
- ``control.RunControl``: what the page asks of the run, carried out in the orchestrator's
  thread (a fault rule: checked, placed, sent to every node; a kill's replacement started), and
  the ride so far (``ride``), which ``save`` writes as a scenario TOML.
"""
