"""The seat of a control law: what the master's control step calls, and how a law is chosen.

A balance law (``PitchLaw``) gets, each control period, the pitch estimate and the pitch
reference with its derivatives, and returns C_theta, the sum of the two wheel torques (N m,
+ drives the wheels forward, which pitches the body back). A turning law (``YawLaw``) gets the
yaw estimate and its reference and returns C_delta = C_L - C_R. The master splits and
saturates them (``firmware.app.torque_split``); the filter, the sensor-loss strategies, the
supervision and the CAN I/O are the master's and stay the same whatever the law.

What the sensor-loss strategies need of a law: while the torque is off (``torque_off``) the
master does not call ``step``, so an integrator or an adaptation does not wind up on a torque
that is not applied; on predicted or held estimates it calls ``step`` as usual. ``reset`` is
called when balancing starts (leaving calibration).

A law is chosen by name (``LawSpec``): a built-in one (``PITCH_LAWS``, ``YAW_LAWS``) or
``"package.module:factory"``, the user's own. A factory is called as
``factory(params, context)`` with the law's parameters (a dict of numbers, checked against the
factory's ``PARAMS``: ``{name: Param(...)}``, absent for a law without parameters) and a
``LawContext`` (the control period, the design model). A law that raises or returns a value
that is not a finite number is the master's NON_FINITE fault (``LawFailure``).
"""

from __future__ import annotations

import importlib
import math
import sys
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any


class PitchLaw(ABC):
    """A balance law: pitch estimate and reference in, C_theta out."""

    @abstractmethod
    def step(self, dt: float, theta: float, theta_dot: float, theta_ref: float = 0.0,
             theta_ref_dot: float = 0.0, theta_ref_ddot: float = 0.0) -> float:
        """C_theta (N m) for this period; ``dt`` is the control period (s), angles in rad."""

    def reset(self) -> None:
        """Balancing starts: back to the initial state (integrators, estimates)."""

    def estimates(self) -> dict[str, float]:
        """What the law estimates online, by name, for telemetry and diagnostics: the paper's
        law has ``g1_hat`` and ``tau_hat``; a law without any returns nothing."""
        return {}


class YawLaw(ABC):
    """A turning law: yaw estimate and reference in, C_delta out."""

    @abstractmethod
    def step(self, dt: float, delta: float, delta_dot: float, delta_ref: float) -> float:
        """C_delta = C_L - C_R (N m) for this period; angles in rad."""

    def reset(self) -> None:
        """Balancing starts."""


@dataclass(frozen=True)
class Param:
    """One parameter a law takes from the scenario, checked like every scenario key."""

    default: float
    lo: float
    hi: float
    unit: str = ""
    help: str = ""


@dataclass(frozen=True)
class PitchModel:
    """The design model: the spec's pitch equation linearised at theta = 0 for the rider the
    law is designed for, theta'' = a theta + b C_theta (b < 0: a forward wheel torque pitches
    the body back). The master is built with it as with any datasheet value."""

    a: float  # 1/s^2
    b: float  # rad/s^2 per N m


@dataclass(frozen=True)
class LawContext:
    """What a factory is given besides its parameters."""

    period_s: float  # the control period
    pitch_model: PitchModel  # for the rider the law is designed for
    yaw_gain: float  # C3 of delta'' = C3 C_delta, the firmware's nominal
    torque_limit_nm: float  # per wheel: the master saturates beyond it


@dataclass(frozen=True)
class LawSpec:
    """Which law, with which parameters: what the master is built with (picklable)."""

    name: str
    params: tuple[tuple[str, float], ...] = ()
    search_path: str | None = None  # where a user's module was found: put on the import path

    @property
    def is_users(self) -> bool:
        return ":" in self.name


class LawFailure(ArithmeticError):
    """The law raised, or returned something that is not a finite number."""


Factory = Callable[[dict[str, float], LawContext], Any]


@dataclass(frozen=True)
class BuiltIn:
    factory: Factory | None  # None: the paper's laws, built from MasterConfig's own fields
    help: str
    params: Mapping[str, Param] = field(default_factory=dict)


def factory_of(spec: LawSpec, built_ins: Mapping[str, BuiltIn]) -> tuple[Factory, Mapping[str, Param]]:
    """The factory a spec names and the parameters it declares. A user's module is imported
    (ImportError, AttributeError when it is not there)."""
    if spec.name in built_ins:
        entry = built_ins[spec.name]
        assert entry.factory is not None, spec.name
        return entry.factory, entry.params
    module_name, _, attr = spec.name.partition(":")
    if spec.search_path and spec.search_path not in sys.path:
        sys.path.insert(0, spec.search_path)
    factory = getattr(importlib.import_module(module_name), attr)
    return factory, getattr(factory, "PARAMS", {})


def checked_number(value: Any, what: str, theta: float) -> float:
    """A law's output as a float, or ``LawFailure`` (``theta``: the estimate it was given)."""
    if type(value) is float and math.isfinite(value):  # the common case, every period: cheap
        return value
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise LawFailure(f"{what} returned {value!r}, not a number (theta_hat {theta})") from None
    if not math.isfinite(out):
        raise LawFailure(f"{what} returned {out} (theta_hat {theta})")
    return out
