"""The ECU's ISO-TP (ISO 15765-2) endpoint, on can-isotp's transport logic, paced by the board.

can-isotp does the segmentation, reassembly and flow control; this module feeds it the
diagnostic frames the board received at its tick and takes what it wants to send. Two
endpoints: the physical one (request ID in, response ID out) and the functional one (the
functional request ID in; its answers go out through the physical one, whose response ID they
use). Diagnostics are served in the board's slack: at most ``FRAMES_PER_TICK`` frames leave per
tick, so a response of many consecutive frames is spread over as many periods (2 ms each at
500 Hz: faster than any tester's STmin asks) and never crowds the control frames out.

can-isotp's own timers (N_Bs, N_Cr: 1 s) run on the host's clock; a tester that stops in the
middle of a transfer is dropped by them, as on a real ECU.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

import can
import isotp

FRAMES_PER_TICK = 1
PADDING = 0xCC  # ISO 15765-2's recommended fill byte



def never_waits(seconds: float) -> None:
    """The logic's wait function: a board's task never sleeps (can-isotp calls its wait
    function once, to check it, when the logic is built: time.sleep's 1 ms per board)."""


PARAMS = {"tx_padding": PADDING, "tx_data_min_length": 8, "stmin": 0, "blocksize": 0,
          "blocking_send": False, "max_frame_size": 4095, "wait_func": never_waits}


class IsoTpLink:
    def __init__(self, request_id: int, response_id: int, functional_id: int | None,
                 make_frame: Callable[[int, bytes, float], can.Message]):
        self.request_id, self.response_id, self.functional_id = request_id, response_id, functional_id
        self._make_frame = make_frame
        self._rx: dict[int, deque[isotp.CanMessage]] = {request_id: deque()}
        self._out: deque[isotp.CanMessage] = deque()
        self.errors = 0  # transport errors can-isotp reported (timeouts, unexpected frames)
        self._work = False  # something to do: a frame in, a response to send, a transfer on
        self._physical = self._endpoint(request_id)
        self._functional = self._endpoint(functional_id) if functional_id is not None else None
        if functional_id is not None:
            self._rx[functional_id] = deque()

    def _endpoint(self, rx_id: int) -> isotp.TransportLayerLogic:
        inbox: deque[isotp.CanMessage] = self._rx.setdefault(rx_id, deque())

        def next_frame(timeout: float) -> isotp.CanMessage | None:
            # The frames of this tick, never waiting (the timeout only matters to can-isotp's
            # threaded stack, which the board does not use).
            return inbox.popleft() if inbox else None

        address = isotp.Address(isotp.AddressingMode.Normal_11bits, txid=self.response_id, rxid=rx_id)
        return isotp.TransportLayerLogic(rxfn=next_frame, txfn=self._out.append, address=address,
                                         error_handler=self._error, params=PARAMS)

    def _error(self, exc: Exception) -> None:
        self.errors += 1

    @property
    def rx_ids(self) -> frozenset[int]:
        return frozenset(self._rx)

    def receive(self, frame: can.Message) -> None:
        """A diagnostic frame the board's controller received."""
        self._work = True
        self._rx[frame.arbitration_id].append(isotp.CanMessage(
            arbitration_id=frame.arbitration_id, dlc=len(frame.data), data=bytes(frame.data)))

    @property
    def active(self) -> bool:
        """Anything to do this tick: frames in or out, a transfer under way. An idle link costs
        the board one attribute read (can-isotp's process() is ~6 us, its state queries take
        a lock)."""
        return self._work

    def requests(self) -> list[tuple[bytes, bool]]:
        """Every request complete by now, with whether it came functionally addressed."""
        out = []
        for endpoint, functional in ((self._physical, False), (self._functional, True)):
            if endpoint is None:
                continue
            endpoint.process()
            while (payload := endpoint.recv()) is not None:
                out.append((bytes(payload), functional))
        return out

    def respond(self, payload: bytes) -> None:
        self._work = True
        self._physical.send(payload)

    def transmit(self, now: float) -> list[can.Message]:
        """This tick's diagnostic frames (flow control included), at most FRAMES_PER_TICK."""
        self._physical.process()
        if self._functional is not None:
            self._functional.process(do_tx=False)
        frames: list[can.Message] = []
        while self._out and len(frames) < FRAMES_PER_TICK:
            msg = self._out.popleft()
            frames.append(self._make_frame(msg.arbitration_id, bytes(msg.data), now))
        p, f = self._physical, self._functional
        self._work = (bool(self._out) or p.transmitting() or p.is_rx_active()
                      or (f is not None and f.is_rx_active()) or any(self._rx.values()))
        return frames

    @property
    def busy(self) -> bool:
        """Frames still waiting to go out."""
        return bool(self._out)
