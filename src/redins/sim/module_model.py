"""Shared pieces of the inertial-module kernels: status bits, fault codes, the grouped
kernel parameters, small linear algebra.

The kernels of the ADC path (:mod:`redins.sim.adc_path`) and of the averaged fast path
(:mod:`redins.sim.averaged_path`) take their parameters in tuples, each one concept
(N modules, m rows per call; SI units: u = rad/s for gyros, m/s² for accelerometers):

``inp``   = (x (m,3) u, instrument frame: the input over each row's interval;
             tc (1|m, 1|N) °C module temperatures; aux (1|m, 3) m/s² specific force for
             the gyros' g-sensitivity; has_aux bool; t (m,) s row end times)
``em``    = (axes (N,3) actual unit axes; sf (N,) scale-factor error; k2 (N,) 1/u
             nonlinearity; b0v (N,) u turn-on bias; btc (N,) u/K bias tempco; stc (N,)
             1/K scale-factor tempco; t_ref °C; gs (N,3) u/(m/s²) g-sensitivity;
             sig_w (N,) u white-noise σ per ADC sample): the module error model
``slow``  = (has_slow bool; nodes (r,N) u slow bias on its grid; node_j0 first row's
             index; node_dt s node spacing)
``tsens`` = (has_tn bool; tnoise (r,N) unit normals of the temperature sensor on its
             grid; tn_j0; tn_dt s; temp_off (N,) °C; temp_sig °C; temp_res °C, 0: none)
``adc``   = (q u per LSB; code_lo, code_hi: the end codes, as floats)
``flt``   = (ftype, fmod, ft0 s, ft1 s, fmag, frozen): the fault table (``faults``)
``ev``    = (ev_idx row, ev_mod module, ev_amp u, eps s): the spike events of the call,
             sorted by (row, module), and the time tolerance of the fault windows
"""

from __future__ import annotations

import math

from redins._jit import njit

from redins.sim.faults import FAULT_CODES

__all__ = ["STATUS_SATURATED", "STATUS_DEAD", "strictly_increasing"]

STATUS_SATURATED = 1
"""Module status bit: the ADC clipped at an end code (in an averaged epoch: the epoch mean
was clipped)."""
STATUS_DEAD = 2
"""Module status bit: the module reports itself dead (a ``dead`` fault)."""

F_BIAS = FAULT_CODES["bias_step"]
F_RAMP = FAULT_CODES["drift_ramp"]
F_NOISE = FAULT_CODES["noise"]
F_SCALE = FAULT_CODES["scale_jump"]
F_STUCK = FAULT_CODES["stuck"]
F_DEAD = FAULT_CODES["dead"]

_CHOL_TINY = 1e-13
"""A Cholesky pivot at or below this fraction of its diagonal entry counts as zero."""


@njit(cache=True, nogil=True)
def strictly_increasing(t) -> bool:
    """Whether every value of the 1-D array t is greater than the one before (NaN: no):
    np.all(np.diff(t) > 0) without the temporary arrays."""
    for i in range(1, t.shape[0]):
        if not t[i] > t[i - 1]:
            return False
    return True


@njit(cache=True, nogil=True)
def _chol_psd(Q, L):
    """Cholesky factor L of a small symmetric positive semi-definite matrix Q (zero
    columns where a pivot vanishes)."""
    p = Q.shape[0]
    for i in range(p):
        for j in range(p):
            L[i, j] = 0.0
    for j in range(p):
        s = Q[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if s <= _CHOL_TINY * abs(Q[j, j]) or s <= 0.0:
            continue
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, p):
            s2 = Q[i, j]
            for k in range(j):
                s2 -= L[i, k] * L[j, k]
            L[i, j] = s2 / d
