"""Block 2, aided: closed-loop error-state extended Kalman filter around the strapdown.

The strapdown (:func:`redins.nav.strapdown.step`) integrates the bias-corrected increments of
every epoch; this filter estimates the errors of that solution and of its inputs, feeds
them back (position, velocity, attitude, sensor biases) and resets its error state to
zero. ``docs/ekf.md`` has the equations. The package, one step per module:

- :mod:`~redins.nav.ekf.layout`: the state (``STATE_LAYOUT``, 25 states), accumulator,
  parameter and counter layouts, declared once as (name, size); offsets derived;
- :mod:`~redins.nav.ekf.propagate`: Φ and Q over a covariance interval;
- :mod:`~redins.nav.ekf.core`: the generic update ``_ekf_update(z, H, R)``, gating,
  noise adaptation, feedback, output;
- one module per aid, each building its z, H, R (``gnss``, ``baro``, ...): the aid registry
  :mod:`redins.core.aids` names each aid's update function (``AidSpec.measurement``), and
  :mod:`~redins.nav.ekf.kernel` calls it;
- :mod:`~redins.nav.ekf.kernel`: the per-epoch loop (mechanise → accumulate → at filter
  epochs propagate → updates → feedback → emit);
- :mod:`~redins.nav.ekf.config` (:class:`EKFConfig`) and :mod:`~redins.nav.ekf.filter`
  (:class:`NavFilter`, the block interface the chain calls).

Units: SI inside (m, m/s, rad, rad/s, m/s², nT for the field); the chain converts to
degrees at its edge. Frames: NED, body FRD, q_b→n scalar first.
"""

from __future__ import annotations

from redins.nav.ekf.config import AIDS, DEFAULT_AIDS, EKFConfig
from redins.nav.ekf.filter import FilterBlock, FilterState, NavFilter, att_sigma_to_phi_cov
from redins.nav.ekf.layout import (  # noqa: F401  (offsets used by the chain, the server, evaluation)
    A_C,
    A_FN,
    A_T,
    C_UPD,
    IA,
    IBA,
    IBB,
    IBG,
    IDD,
    IGP,
    IHI,
    IR,
    IV,
    IW,
    K_ARW,
    K_BARO,
    K_GP_W,
    K_GV_GM,
    K_GV_TAU,
    K_GV_W,
    K_MAG,
    K_TCOV,
    K_VRW,
    N_ACC,
    N_AIDS,
    N_CNT,
    NCORE,
    NX,
    STATE_NAMES,
)
from redins.nav.ekf.propagate import _add_q, _propagate  # noqa: F401  (evaluation.covariance)
from redins.nav.ekf.core import _att_jacobian  # noqa: F401  (evaluation.covariance_report)

__all__ = [
    "AIDS",
    "DEFAULT_AIDS",
    "NX",
    "STATE_NAMES",
    "EKFConfig",
    "FilterBlock",
    "FilterState",
    "NavFilter",
    "att_sigma_to_phi_cov",
]
