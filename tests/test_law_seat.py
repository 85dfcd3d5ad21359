"""The master's seat for a control law (firmware.app.laws): the baselines against the numbers
they are derived from, a user's law riding in lockstep, through the pytest plugin, in real time
and in a two-worker campaign, and every way a law can fail, refused before the run or turned
into the firmware's NON_FINITE fault."""

from __future__ import annotations

import csv
import math
import subprocess
import textwrap

import numpy as np
import pytest
from scipy.linalg import solve_continuous_are

import can_dbc
from firmware.app.laws import LawFailure, PitchModel
from firmware.app.laws.backstepping import AdaptiveBackstepping
from firmware.app.laws.lqr import PARAMS as LQR_PARAMS
from firmware.app.laws.lqr import lqr_gains
from firmware.app.laws.pd import KD, KP, PitchPD
from firmware.config import NOMINAL_PITCH_MODEL
from hil import api as sil_api
from hil import scenarios as scenario_mod
from hil.campaign import results
from hil.scenarios.laws import pitch_model
from tests.cli import escooter, read_summary, run_cmd, udp_bus
from tests.processes import READY_WAIT_S

# A user's module, as a control engineer would write one beside a scenario. ``Gains`` reports a
# constant estimate so that the telemetry on the bus shows which law the master ran; the others
# fail on purpose after ``after`` calls (1000 calls: 2 s of balancing at 500 Hz).
USER_LAW = textwrap.dedent('''
    from firmware.app.laws import Param, PitchLaw

    class Gains(PitchLaw):
        PARAMS = {"kp": Param(900.0, 0.0, 5000.0, "N m/rad"), "kd": Param(90.0, 0.0, 500.0),
                  "scale": Param(1.0, 0.0, 2.0)}

        def __init__(self, params, context):
            self.kp, self.kd, self.scale = params["kp"], params["kd"], params.get("scale", 1.0)

        def step(self, dt, theta, theta_dot, theta_ref=0.0, theta_ref_dot=0.0, theta_ref_ddot=0.0):
            return self.scale * (self.kp * (theta - theta_ref) + self.kd * (theta_dot - theta_ref_dot))

        def estimates(self):
            return {"g1_hat": -1.25, "tau_hat": 0.025}

    class Failing(Gains):
        PARAMS = {"after": Param(1000.0, 0.0, 1e6)}

        def __init__(self, params, context):
            super().__init__({"kp": 900.0, "kd": 90.0}, context)
            self.after, self.calls = params["after"], 0

        def step(self, *args):
            self.calls += 1
            return self.fail() if self.calls > self.after else super().step(*args)

    class Raising(Failing):
        def fail(self):
            raise ZeroDivisionError("gain scheduling table empty")

    class NaN(Failing):
        def fail(self):
            return float("nan")

    class Nothing(Failing):
        def fail(self):
            return None

    def broken_factory(params, context):
        raise RuntimeError("no calibration file")
''')


@pytest.fixture
def seat(tmp_path):
    """A folder with the user's law module and a 3 s scenario riding it from 0.05 rad."""
    (tmp_path / "my_law.py").write_text(USER_LAW)
    path = tmp_path / "ride.toml"
    path.write_text('duration_s = 3.0\n[initial]\ntheta_rad = 0.05\n'
                    '[controller]\nlaw = "my_law:Gains"\n')
    return path


def user_scenario(seat, law: str, params: str = "") -> str:
    path = seat.parent / f"{law.partition(':')[2]}.toml"
    path.write_text(seat.read_text().replace('"my_law:Gains"', f'"{law}"')
                    + (f"[controller.params]\n{params}\n" if params else ""))
    return str(path)


def telemetry_estimates(result) -> set[tuple[float, float]]:
    return {(round(f["G1Hat"], 6), round(f["TauHat"], 6)) for f in result.frames("MASTER_TELEMETRY")}


# -- the baselines, against what they are derived from --------------------------------------

@pytest.mark.parametrize("theta,theta_dot", [(0.02, 0.0), (0.0, 0.1), (-0.03, 0.25)])
def test_pd_is_the_paper_law_linearised_at_its_start(theta, theta_dot):
    # The paper's law at g1_hat0, with no integral yet and tau_hat 0, is C = -g1_hat0 ((1 + c1 +
    # k1 k2) theta + (k1 + k2) theta'): 794.002 and 82.8. A sign or a gain wrong in pd.py differs.
    assert (KP, KD) == pytest.approx((2 * (1 + 0.001 + 15 * 26.4), 2 * (15 + 26.4)), rel=1e-12)
    paper = AdaptiveBackstepping().step(0.002, theta, theta_dot)
    assert PitchPD().step(0.002, theta, theta_dot) == pytest.approx(paper, rel=1e-9, abs=1e-12)


def test_the_firmwares_riderless_model_is_the_plant_linearised():
    # firmware.config's closed form of eq. (23) at theta = 0 against the plant's own equations,
    # differentiated numerically (central differences: agree to ~1e-9 relative).
    sc = scenario_mod.load("default").with_values({("rider", "mass_kg"): 0.0}, "test")
    model = pitch_model(sc)
    assert (model.a, model.b) == pytest.approx((NOMINAL_PITCH_MODEL.a, NOMINAL_PITCH_MODEL.b), rel=1e-8)


@pytest.mark.parametrize("rider_kg", [0.0, 75.0, 120.0])
def test_lqr_gains_solve_the_riccati_equation_and_stabilise(rider_kg):
    model = pitch_model(scenario_mod.load("default").with_values({("rider", "mass_kg"): rider_kg}, "t"))
    q, qd, r = (LQR_PARAMS[k].default for k in ("q_theta", "q_rate", "r"))
    k_theta, k_rate = lqr_gains(model, q, qd, r)
    # scipy's numerical CARE solution: u = -R^-1 B' P x, and our C = k_theta theta + k_rate theta'
    a = np.array([[0.0, 1.0], [model.a, 0.0]])
    b = np.array([[0.0], [model.b]])
    p = solve_continuous_are(a, b, np.diag([q, qd]), np.array([[r]]))
    assert [k_theta, k_rate] == pytest.approx((-(b.T @ p) / r).ravel().tolist(), rel=1e-9)
    poles = np.linalg.eigvals(a + b @ np.array([[k_theta, k_rate]]))
    assert np.all(poles.real < -5.0)  # Bryson's weights: no pole slower than 5 rad/s
    if rider_kg == 75.0:  # the figures lqr.py's docstring quotes
        assert (k_theta, k_rate) == pytest.approx((1148.0, 136.0), abs=0.7)
        assert sorted(poles.real) == pytest.approx([-22.8, -10.4], abs=0.05)


def test_lqr_refuses_a_model_without_input():
    with pytest.raises(ValueError, match="no torque input"):
        lqr_gains(PitchModel(43.0, 0.0), 1.0, 1.0, 1.0)


# -- a user's law rides -------------------------------------------------------------------

def test_a_users_law_rides_the_default_scenario_in_lockstep_and_its_parameters_reach_it(
        seat, tmp_path, monkeypatch):
    monkeypatch.chdir(seat.parent)  # the module is found in the current folder, as --law finds it
    ridden = sil_api.run("default", law="my_law:Gains", out=tmp_path / "a")
    assert ridden.summary["verdict"] == "stayed up" and ridden.master_fault == "NONE"
    assert telemetry_estimates(ridden) == {(-1.25, 0.025)}  # the user's object balanced it
    # scale 0: no torque at all, so the 2 deg start falls (kp = 0 alone does not: the wheels'
    # damping torque drives them under the body)
    floppy = sil_api.run("default", law="my_law:Gains", out=tmp_path / "b", law_params={"scale": 0.0})
    assert floppy.fell and floppy.summary["fall_time_s"] < 2.0


def test_a_law_passed_as_an_object_through_the_pytest_plugin(seat, sil, monkeypatch):
    monkeypatch.syspath_prepend(str(seat.parent))
    import my_law  # noqa: PLC0415 - the module the test just wrote

    result = sil.run("default", law=my_law.Gains, duration_s=3.0)
    assert not result.fell and telemetry_estimates(result) == {(-1.25, 0.025)}
    with pytest.raises(scenario_mod.ScenarioError, match="top of an importable module"):
        sil.run("default", law=lambda params, context: None)


@pytest.mark.parametrize("law,said", [
    ("Raising", "ZeroDivisionError: gain scheduling table empty"),
    ("NaN", "returned nan"),
    ("Nothing", "returned None, not a number"),
])
def test_a_law_that_fails_mid_ride_is_the_firmwares_non_finite_fault(seat, tmp_path, law, said):
    result = sil_api.run(user_scenario(seat, f"my_law:{law}", "after = 1000"), out=tmp_path / "r")
    assert result.master_fault == "NON_FINITE"
    log = result.log("master")
    assert said in log and "NON_FINITE" in log
    # never sent as a torque: after the fault every command is 0 with Enable 0
    emergency = min(f["t"] for f in result.frames("EMERGENCY"))
    late = [f for f in result.frames("MASTER_TORQUE_CMD_L") if f["t"] > emergency]
    assert late and all(f["TorqueCmd"] == 0.0 and f["Enable"] == "OFF" for f in late)
    assert all(math.isfinite(f["TorqueCmd"]) for f in result.frames("MASTER_TORQUE_CMD_L"))


def test_the_failure_is_wrapped_where_the_law_is_called():
    # What the master catches: a law's own exception comes out as LawFailure (an ArithmeticError)
    from firmware.app.balance import BalanceController  # noqa: PLC0415
    from firmware.config import MasterConfig  # noqa: PLC0415

    assert issubclass(LawFailure, ArithmeticError)
    controller = BalanceController(MasterConfig())
    controller.pitch.step = lambda *a: 1 / 0
    with pytest.raises(LawFailure, match="ZeroDivisionError"):
        controller.step(0.002, 0.0, 0.0, 0.0, 0.0)
    controller = BalanceController(MasterConfig())
    controller.yaw.step = lambda *a: "fast"
    with pytest.raises(LawFailure, match="the turning law returned 'fast', not a number"):
        controller.step(0.002, 0.0, 0.0, 0.0, 0.0)


# -- refused before the run: one line, exit 2 ---------------------------------------------

@pytest.mark.parametrize("law,params,said", [
    ("no_such_module:Law", "", "no module 'no_such_module' on the Python path, nor in"),
    ("my_law:Missing", "", "cannot load it: AttributeError"),
    ("my_law:broken_factory", "", "building it failed: RuntimeError: no calibration file"),
    ("my_law:Gains", "ki = 3.0", "unknown parameter [controller.params] 'ki'; its parameters: kp, kd, scale"),
    ("my_law:Gains", "kp = -1.0", "kp"),
    ("pd", "kp = 1e9", "kp"),
    ("json:loads", "", None),  # a module that is there but no law: its factory fails to build
    ("not a law", "", "is not a law: built-in adaptive_backstepping, pd, lqr"),
])
def test_a_law_that_cannot_be_built_is_refused_in_one_line(seat, tmp_path, law, params, said):
    res = escooter("run", "--lockstep", "--scenario", user_scenario(seat, law, params),
                   "--out", tmp_path / "out")
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    assert "[controller" in lines[0] and (said is None or said in lines[0]), lines[0]
    assert not (tmp_path / "out").exists()  # nothing ran, nothing written


def test_the_papers_keys_and_a_laws_table_do_not_mix(seat, tmp_path):
    paper = seat.parent / "paper.toml"
    paper.write_text("[controller]\nk1 = 14.0\n[controller.params]\nkp = 3.0\n")
    res = escooter("run", "--lockstep", "--scenario", paper, "--out", tmp_path / "o")
    assert res.returncode == 2 and "takes its parameters as [controller] k1" in res.stderr
    pd_with_k1 = seat.parent / "pd_k1.toml"
    pd_with_k1.write_text('[controller]\nlaw = "pd"\nk1 = 14.0\n')
    res = escooter("run", "--lockstep", "--scenario", pd_with_k1, "--out", tmp_path / "o")
    assert res.returncode == 2 and "[controller] k1 is the adaptive_backstepping law's" in res.stderr


def test_law_on_the_command_line_picks_a_built_in(tmp_path):
    res = escooter("run", "--lockstep", "--scenario", "rest_10s", "--duration", "1.0",
                   "--law", "lqr", "--out", tmp_path / "o")
    assert res.returncode == 0, res.stderr
    s = read_summary(tmp_path / "o")
    assert not s["fell"]
    # an LQR has no online estimate: the telemetry's G1Hat is 0 where the paper's starts at -2
    result = sil_api.Result(tmp_path / "o", s, can_dbc.default_database())
    assert {f["G1Hat"] for f in result.frames("MASTER_TELEMETRY")} == {0.0}


# -- in real time, and in a campaign on two workers ---------------------------------------

@pytest.mark.realtime
def test_a_users_law_rides_the_default_scenario_in_real_time(seat, tmp_path, reaper):
    out = tmp_path / "rt"
    res = subprocess.run(run_cmd(out, udp_bus(), "--scenario", "default", "--law", "my_law:Gains"),
                         cwd=seat.parent, capture_output=True, text=True, timeout=READY_WAIT_S + 60)
    s = read_summary(out)
    assert s["verdict"] in ("stayed up", "host overrun"), res.stderr[-2000:]  # a busy host's first
    assert res.returncode == (0 if s["verdict"] == "stayed up" else 3)
    result = sil_api.Result(out, s, can_dbc.default_database())
    assert telemetry_estimates(result) == {(-1.25, 0.025)}  # the nodes imported the user's module


@pytest.mark.campaign
def test_a_users_law_rides_the_default_scenario_in_a_two_worker_campaign(seat, tmp_path):
    matrix = tmp_path / "laws.toml"
    matrix.write_text('scenario = "default"\nseeds = 2\n[axes]\n"controller.law" = ["my_law:Gains"]\n'
                      '"controller.params.scale" = [0.0, 1.0]\n')
    res = escooter("campaign", matrix, "--out", tmp_path / "c", "--workers", 2, cwd=seat.parent,
                   timeout=600)
    assert res.returncode == 0, res.stderr
    rows = {(r["controller.params.scale"], r["seed"]): r
            for r in csv.DictReader((tmp_path / "c" / results.RESULTS_CSV).open())}
    assert len(rows) == 4 and not any(r["error"] for r in rows.values())
    assert {k: r["fell"] for k, r in rows.items()} == {  # the parameter reached the law
        ("0.0", "0"): "true", ("0.0", "1"): "true", ("1.0", "0"): "false", ("1.0", "1"): "false"}
    ridden = tmp_path / "c" / rows[("1.0", "0")]["folder"]
    result = sil_api.Result(ridden, read_summary(ridden), can_dbc.default_database())
    assert telemetry_estimates(result) == {(-1.25, 0.025)}  # a worker imported the user's module
    assert float(rows[("1.0", "0")]["pitch_rms_deg"]) > 0 and float(rows[("1.0", "0")]["torque_rms_nm"]) > 0


def test_a_scenario_given_as_an_object_runs_with_its_values(tmp_path):
    # hil.api.run takes a Scenario as loaded and changed (hil.bench.rough_ride's variants)
    sc = scenario_mod.load("rest_10s").with_values({("controller", "law"): "lqr"}, "test")
    result = sil_api.run(sc, duration_s=1.0, out=tmp_path / "o")
    assert result.summary["scenario"].startswith("rest_10s") and not result.fell
    assert telemetry_estimates(result) == {(0.0, 0.0)}  # the LQR ran: no online estimate
