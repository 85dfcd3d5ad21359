"""Fault injection on the bus: rules (``rules``), the python-can bus wrapper that applies them
at every board's edge (``bus``), and the record of every injected fault (``record``).

Faults act on frames, never on the physics: a rule drops, delays, corrupts, duplicates or
repeats frames at one board's receiver (``rx``, the wire and the other boards keep the frame
as sent) or at its sender (``tx``, nobody sees the original), silences a board, or kills it.
"""
