"""The bench's rider: the rider's lean, the handlebar and the pushes as BENCH_RIDER frames set
them (the live page of ``run --watch`` sends them).

Until the first frame the scenario's profiles hold. A frame's values act from its arrival, in
scenario time (after release; before release: from release on): the lean and the handlebar step
there (``Profile.then``), and a new PushCount starts a push of the frame's force and duration
at the combined centre of gravity. A frame that repeats what the last one said changes nothing,
so the frame's 100 ms repetitions cost nothing. What the frames did is a scenario again
(``lean``, ``handlebar``, ``pushes``): a ride saved from the page replays as the same inputs.
"""

from __future__ import annotations

import math
from dataclasses import replace

from plant.params import Push, ScooterParams
from plant.profiles import Profile

MESSAGE = "BENCH_RIDER"


class BenchRider:
    def __init__(self, params: ScooterParams, handlebar: Profile):
        self.params = params  # the scooter's, with the rider's lean and pushes as they are now
        self.handlebar = handlebar  # rad over scenario time
        self._last: tuple[float, float, int] | None = None  # lean, handlebar (deg), push count

    def follow(self, signals: dict, t: float) -> bool:
        """A BENCH_RIDER frame that arrived at scenario time ``t`` (>= 0); whether it changed
        anything."""
        lean, bar, count = float(signals["Lean"]), float(signals["Handlebar"]), int(signals["PushCount"])
        last = self._last
        self._last = (lean, bar, count)
        params, changed = self.params, False
        if last is None or lean != last[0]:
            params = replace(params, rider_lean=params.rider_lean.then(t, math.radians(lean)))
            changed = True
        if last is None or bar != last[1]:
            self.handlebar = self.handlebar.then(t, math.radians(bar))
            changed = True
        # Pushes counted from 0: a count other than the last one's is a new push.
        if count != (last[2] if last is not None else 0) and signals["PushDuration"] > 0:
            push = Push(t, float(signals["PushDuration"]), float(signals["PushForce"]))
            params = replace(params, pushes=(*params.pushes, push))
            changed = True
        self.params = params
        return changed
