"""The test panel of a real-time run's page (``run --watch``): the rider, pushes, faults and
diagnostics, each a call on the run's ``hil.drive.control.RunControl``.

- the rider's lean (forward +) and the handlebar: sliders, and the arrow keys (up/down lean by
  0.5 deg, left/right turn by 5 deg) anywhere on the page but in a text field; each change is a
  BENCH_RIDER frame on the bus at once;
- a push of the force and duration given;
- fault buttons, each a rule of ``--fault``'s grammar with its window from the click: drop the
  sensors for 300 ms, kill a motor slave (back after 2 s), a babbling node (1 s), bit errors at
  a motor slave (1 s), and any rule typed in;
- diagnostics: read or clear a board's DTCs (UDS through the run's tester);
- "Save this ride": the ride so far as RUN/ride.toml (written at the end of the run anyway).

Every action's answer (the rule as the run took it, a refusal, the DTCs read) shows in the
panel's log, newest first. ``watch --log`` (a recording) has no panel: there is nothing to drive.
"""

from __future__ import annotations

import html
from collections import deque
from functools import partial
from typing import Literal

from bokeh.events import DocumentReady
from bokeh.layouts import column, row
from bokeh.models import CustomJS
from bokeh.models.widgets import Button, Div, NumericInput, Select, Slider, TextInput

from hil.diag import ECU_NAMES
from hil.watch.tables import table

SENSOR_DROP = "drop message=PLANT_SENSORS duration_s=0.3"
KILL_MOTOR = "kill board={board} duration_s=2"  # duration_s: down this long (hil.drive.control)
BABBLE = "babble message=0x001 load=0.5 duration_s=1"
BIT_ERRORS = "bit_error board={board} p=0.5 duration_s=1"
MOTORS = ("motor-left", "motor-right")
ButtonKind = Literal["default", "primary", "success", "warning", "danger", "light"]
LOG_LINES = 8
KEYS_JS = """
if (window.escooterKeys) { return; }
window.escooterKeys = true;
document.addEventListener('keydown', (e) => {
  const t = e.target;
  if (t && (t.tagName === 'INPUT' || t.tagName === 'TEXTAREA' || t.isContentEditable)) { return; }
  const steps = {ArrowUp: [lean, 0.5], ArrowDown: [lean, -0.5],
                 ArrowLeft: [bar, -5], ArrowRight: [bar, 5]};
  const step = steps[e.key];
  if (!step) { return; }
  e.preventDefault();
  const [s, d] = step;
  s.value = Math.max(s.start, Math.min(s.end, Math.round((s.value + d) * 100) / 100));
});
"""


class Panel:
    """The widgets of one page, wired to ``control``; ``layout`` is what the page shows."""

    def __init__(self, doc, control):
        self.doc, self.control = doc, control
        self.lines: deque[str] = deque(maxlen=LOG_LINES)
        self.lean = Slider(start=-20, end=20, value=0, step=0.5, title="rider lean (deg, + forward)",
                           name="lean", sizing_mode="stretch_width")
        self.bar = Slider(start=-60, end=60, value=0, step=1, title="handlebar (deg)",
                          name="handlebar", sizing_mode="stretch_width")
        self.lean.on_change("value", lambda _a, _o, new: self._rider(lean=new))
        self.bar.on_change("value", lambda _a, _o, new: self._rider(handlebar=new))
        doc.js_on_event(DocumentReady, CustomJS(args={"lean": self.lean, "bar": self.bar},
                                                code=KEYS_JS))
        self.force = NumericInput(value=300, low=-2000, high=2000, title="push force (N, + forward)",
                                  name="push-force", width=150)
        self.duration = NumericInput(value=0.2, low=0.01, high=2.55, mode="float",
                                     title="push duration (s)", name="push-duration", width=150)
        push = self._button("Push", "push", self._push, "primary")
        faults = [self._button("Drop sensors 300 ms", "drop-sensors", partial(self._fault, SENSOR_DROP))]
        for board in MOTORS:
            faults.append(self._button(f"Kill {board} (back after 2 s)", f"kill-{board}",
                                       partial(self._fault, KILL_MOTOR.format(board=board))))
        faults.append(self._button("Babbling node 1 s", "babble", partial(self._fault, BABBLE)))
        for board in MOTORS:
            faults.append(self._button(f"Bit errors at {board} 1 s", f"bit-errors-{board}",
                                       partial(self._fault, BIT_ERRORS.format(board=board))))
        self.rule = TextInput(placeholder="a --fault rule, e.g. delay message=MASTER_TORQUE_CMD_L "
                                          "delay_ms=5 duration_s=1", name="rule",
                              sizing_mode="stretch_width")
        typed = self._button("Inject", "inject", lambda: self._fault(self.rule.value))
        boards: list[str | None] = list(ECU_NAMES)
        self.board = Select(options=boards, value=boards[0], title="board", width=150)
        read = self._button("Read DTCs", "read-dtc", partial(self._diag, "read-dtc"))
        clear = self._button("Clear DTCs", "clear-dtc", partial(self._diag, "clear-dtc"))
        save = self._button("Save this ride", "save", self._save, "success")
        self.log = Div(text="", name="panel-log", sizing_mode="stretch_width")
        self.layout = column(
            Div(text="<h3>Panel</h3>"), row(self.lean, self.bar, sizing_mode="stretch_width"),
            row(self.force, self.duration, push), row(*faults, sizing_mode="stretch_width"),
            row(self.rule, typed, sizing_mode="stretch_width"), row(self.board, read, clear, save),
            self.log, sizing_mode="stretch_width")

    @staticmethod
    def _button(label: str, name: str, action, kind: ButtonKind = "default") -> Button:
        button = Button(label=label, name=name, button_type=kind, width_policy="min")
        button.on_click(lambda: action())
        return button

    def _say(self, text: str) -> None:
        self.lines.appendleft(text)
        shown = "\n".join(html.escape(line) for line in self.lines)
        self.log.text = f"<pre style='margin:0'>{shown}</pre>"

    def _later(self, text: str) -> None:
        """From another thread (the orchestrator's, the tester's): onto the page's own."""
        self.doc.add_next_tick_callback(partial(self._say, text))

    def _rider(self, lean=None, handlebar=None) -> None:
        if self.control.set_rider(lean, handlebar) is None:
            self._say("no run is going: the rider's inputs go nowhere")

    def _push(self) -> None:
        force, duration = self.force.value, self.duration.value
        if force is None or duration is None or not 0 < float(duration) <= 2.55:
            self._say("push: give a force and a duration of 0.01 to 2.55 s")
            return
        if self.control.push(float(force), float(duration)) is None:
            self._say("no run is going: nothing to push")
        else:
            self._say(f"push {float(force):g} N for {float(duration):g} s")

    def _fault(self, text: str) -> None:
        text = (text or "").strip()
        if not text:
            self._say("type a --fault rule first")
            return
        self.control.fault(text).add_done_callback(lambda f: self._later(f.result()))

    def _diag(self, request: str) -> None:
        board = self.board.value
        self.control.diag(board, request).add_done_callback(
            lambda f: self._later(describe_answer(board, f.result())))

    def _save(self) -> None:
        path = self.control.save()
        self._say(f"ride saved: {path}; escooter-sil run --lockstep --scenario {path} rides it again"
                  if path is not None else "no ride to save yet")


def describe_answer(board: str, result: dict) -> str:
    """One line of a tester's answer: the request, then what came back."""
    response = result.get("response")
    dtcs = result.get("dtcs")
    if isinstance(dtcs, list):
        shown = ", ".join(f"{d.get('dtc')} {d.get('name') or ''} (status {d.get('status')})"
                          for d in dtcs)
        response = f"{len(dtcs)} DTC{'s' if len(dtcs) != 1 else ''}" + (f": {shown}" if dtcs else "")
    return f"{board} {result.get('request', '')}: {response}"


def run_html(control) -> str:
    """The driven run's bus and each node's CAN controller, as the nodes last said."""
    model = control.bus_model()
    if model is None:
        return ""
    rows = control.boards()
    return ("<div><h3>Bus and CAN controllers</h3>"
            f"<p>bus: {html.escape(model)}</p>"
            f"{table(('board', 'CAN controller', 'deadline misses', 'host overruns'), rows)}</div>")
