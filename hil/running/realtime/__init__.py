"""Real time: one OS process per board on a real bus, supervised by ``escooter-sil run``.

- ``orchestrator``: the run: start the nodes, supervise them, stop them, summarise;
- ``children``: the board processes as the orchestrator sees them, and their protocol lines;
- ``events``: what the nodes said, kept in the orchestrator's thread;
- ``seats``: the user's own boards in their seats (``--external``);
- ``tap``: the orchestrator's own handle on the bus, and bus.log from the boards' journals;
- ``journal``: what each board put on the wire, and bus.log merged from the journals;
- ``report``: the run's summary from the nodes' reports;
- ``status``: the run's status line on the terminal;
- ``node``: one board's process from power-up to report (``escooter-sil node``);
- ``link``: a supervised node's side of the orchestrator's lines (the plan, start, release);
- ``runner``: one board's periodic loop on the monotonic clock, and what it measures of the host;
- ``host``: what a node asks of its host (SCHED_FIFO, the garbage collector);
- ``protocol``: the typed lines a node and the orchestrator exchange.
"""
