"""Running a scenario: the plan, the boards' wiring, and the two ways of running them.

- ``plan``: ``RunPlan``, built once per variant: the scenario, the bus, which boards are emulated
  or external, the fault rules placed and the kill schedule;
- ``boards``: each board built from the scenario (the same code in both modes), and the DBC
  checked for the boards;
- ``lockstep``: the five boards in one process on a simulated clock;
- ``realtime``: one OS process per board on a real bus, supervised;
- ``direct``: the plant and the master's control law coupled without CAN (a testbench);
- ``progress``: the progress bar of long runs.
"""
