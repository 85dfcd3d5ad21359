"""``escooter-sil watch``: a live dashboard of the bus in the browser (the ``[watch]`` extra).

- ``live.LiveView``: a python-can Listener that decodes every frame with the DBC and keeps what
  the page shows (signal time series, board states, frame counts, bus load, E2E rejections).
  It needs nothing but the bus and the DBC, so it works on a real scooter's CAN too, and it
  does not import Bokeh;
- ``page``: the Bokeh document (plots, the table of states and counts, the 100 ms update);
- ``server``: the Bokeh server on 127.0.0.1, fed from a live bus or a recorded log.
"""
