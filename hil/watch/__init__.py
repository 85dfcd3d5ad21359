"""``escooter-sil watch``: a live dashboard of the bus in the browser (the ``[watch]`` extra).

- ``live.LiveView``: a python-can Listener that decodes every frame with the DBC and keeps what
  the page shows (signal time series, board states, frame counts, bus load, E2E rejections).
  It needs nothing but the bus and the DBC, so it works on a real scooter's CAN too, and it
  does not import Bokeh;
- ``faults``: a run's fault rules and what each has done (from the run's records: a fault
  leaves no mark on the bus);
- ``page``: the Bokeh document: every series on one 40 ms min/max grid (``Grid``), the fast
  plots redrawn at every 80 ms update, the slow ones and the tables at every fifth;
- ``server``: the Bokeh server on 127.0.0.1, fed from a live bus or a recorded log, or served
  beside a run (``run --watch``) that feeds it from its own receiver.
"""
