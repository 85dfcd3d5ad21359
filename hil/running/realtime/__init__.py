"""Real time: one OS process per board on a real bus, supervised by ``escooter-sil run``.

- ``runner``: one board's periodic loop on the monotonic clock, and what it measures of the host;
- ``node``: one board's process from power-up to report (``escooter-sil node``);
- ``protocol``: the typed lines a node and the orchestrator exchange;
- ``orchestrator``: the run: start the nodes, supervise them, stop them, summarise;
- ``children``: the board processes as the orchestrator sees them;
- ``tap``: the orchestrator's own handle on the bus, and bus.log from the boards' journals;
- ``report``: the run's summary from the nodes' reports.
"""
