"""The laws a master can be built with, by name, and building the chosen ones.

``adaptive_backstepping`` (the paper's, the default) takes its gains from ``MasterConfig.gains``
and the yaw ``pd`` from ``MasterConfig.yaw`` (the scenario's ``[controller] k1 ...`` and
``yaw_zeta``, ``yaw_omega_n``); the others take their parameters from the ``LawSpec``.
"""

from __future__ import annotations

from firmware.app.laws import BuiltIn, LawContext, LawSpec, PitchLaw, YawLaw, factory_of, lqr, pd
from firmware.app.laws.backstepping import AdaptiveBackstepping
from firmware.app.yaw_pd import YawPD
from firmware.config import NOMINAL_C3, MasterConfig

PAPER_LAW = "adaptive_backstepping"
YAW_PD = "pd"
PITCH_LAWS = {
    PAPER_LAW: BuiltIn(None, "the paper's adaptive integral backstepping "
                       "(eq. 61); gains: [controller] k1, k2, c1, k4, k5, g1_hat0"),
    "pd": BuiltIn(pd.make, "PD on the pitch error: the paper's law linearised at g1_hat0",
                  pd.PARAMS),
    "lqr": BuiltIn(lqr.make, "LQR on (theta, theta'), designed for the design model's rider",
                   lqr.PARAMS),
}
YAW_LAWS = {
    YAW_PD: BuiltIn(None, "the paper's yaw PD; tuning: [controller] "
                    "yaw_zeta, yaw_omega_n"),
}


def context(config: MasterConfig) -> LawContext:
    return LawContext(config.period_s, config.pitch_model, NOMINAL_C3, config.torque_limit_nm)


def build_pitch_law(config: MasterConfig) -> PitchLaw:
    if config.law.name == PAPER_LAW:
        return AdaptiveBackstepping(config.gains)
    return _build(config.law, PITCH_LAWS, PitchLaw, config)


def build_yaw_law(config: MasterConfig) -> YawLaw:
    if config.yaw_law.name == YAW_PD:
        return YawPD(NOMINAL_C3, config.yaw)
    return _build(config.yaw_law, YAW_LAWS, YawLaw, config)


def _build(spec: LawSpec, built_ins, kind: type, config: MasterConfig):
    factory, declared = factory_of(spec, built_ins)
    params = {name: p.default for name, p in declared.items()}
    params.update(spec.params)
    law = factory(params, context(config))
    if not isinstance(law, kind):
        raise TypeError(f"{spec.name} made a {type(law).__name__}, not a {kind.__name__} "
                         f"(firmware.app.laws)")
    return law
