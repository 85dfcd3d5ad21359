"""Fault injection: rules (``rules``), placed on the boards once per run (``plan``), the python-can
bus wrapper that applies them at every board's edge (``bus``), the schedules of a board's task
faults (``kills``: its power cut; ``stalls``: its task held up), and the record of every injected
fault (``record``).

Faults act on frames and tasks, never on the physics: a rule drops, delays, corrupts,
duplicates or repeats frames at one board's receiver (``rx``, the wire and the other boards keep
the frame as sent) or at its sender (``tx``, nobody sees the original), silences a board, holds
its task up, or kills it.
"""
