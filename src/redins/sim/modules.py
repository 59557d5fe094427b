"""A bank of N single-axis inertial sensor modules (gyros or accelerometers).

Each module is one single-axis MEMS sensor with its low-pass filter, its ADC and its
temperature sensor, as in the paper ("each module: a single-axis accelerometer or gyro
with a filter and a 12-bit ADC; built-in temperature sensors"). Pipeline of one ADC
sample k of module i (u: rad/s for gyros, m/s² specific force for accelerometers;
``docs/sensors.md`` has the full equations)::

    p      = a_iᵀ x_k                               projection on the ACTUAL axis
    y      = (1 + s_i + s_T,i·ΔT + σ_fault) p + k2_i p²   scale factor, nonlinearity, temp.
           + b0_i + b_T,i·ΔT + b_slow,i(t) + g_iᵀ f_k     bias: turn-on, temperature,
                                                          instability + random walk,
                                                          g-sensitivity (gyros)
           + (N/√Δt)·w_k                             white noise (ARW / VRW), w ~ N(0,1)
           + analog faults                            bias step, ramp, noise factor, SF jump
    y_f    = H(z) y                                   Butterworth low-pass (order 0-2),
                                                      state carried across calls
    code   = clip(round(y_f / LSB), −2^(B−1), 2^(B−1)−1)     B-bit ADC (saturation)
           + digital faults                           spikes, stuck, dead
    value  = code·LSB + 0                              what a user gets from the code

with ΔT = T − T_ref and a_i the module's actual axis (nominal axis tilted by a random
misalignment). ``ideal=True`` gives perfect modules: value = nominal axisᵀ x exactly.

Two ways to run the same bank (the same per-module draws for a seed):

* :meth:`ModuleBank.step` — the ADC path, one call per chunk of ADC samples.
* :meth:`ModuleBank.step_averaged` — the statistically equivalent fast path that returns
  directly the average of n consecutive ADC samples (one call per chunk of epochs).

Random numbers: a root ``SeedSequence`` is split into independent streams — per-module
constants, slow bias processes, ADC-path white noise, fast-path noise, temperature-sensor
noise, fault events — so the constants do not depend on which path runs, the slow bias
realisation (drawn on a fixed time grid in fixed blocks) is the same in both paths for
the same times, and any split of a run into chunks reproduces one big call bit for bit.
All normals are pre-drawn with ``numpy.random.Generator`` and passed into the numba
kernels.
"""


from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import linalg, signal

from redins.core.errors import ConfigError
from redins.sensors.presets import SensorParams, SensorPreset, load_sensor_preset, resolve_params
from redins.sim.adc_path import _adc_kernel
from redins.sim.averaged_path import _avg_kernel, _avg_kernel_ma1
from redins.sim.faults import Fault, build_fault_table
from redins.sim.module_model import STATUS_DEAD, STATUS_SATURATED, _chol_psd, strictly_increasing
from redins.sim.processes import _IidGrid, _SlowBias
from redins.sim.rng import fill_normals, normals


__all__ = [
    "STATUS_SATURATED",
    "STATUS_DEAD",
    "ModuleOutput",
    "ModuleBank",
    "status_word",
    "make_imu",
]


_SUB = 1 << 15  # rows per kernel call inside step / step_averaged (bounded scratch memory)
_EPS_DT = 1e-6
"""Time tolerance of the fault windows, in ADC sample intervals."""


def status_word(status: np.ndarray) -> np.ndarray:
    """(m, N) per-module status bits → (m,) uint16 word, bit k−1 set if module k has any
    status bit set (the layout of the sensor-bus IMU packet)."""
    s = np.asarray(status)
    w = np.zeros(s.shape[0], dtype=np.uint16)
    for k in range(s.shape[1]):
        w |= ((s[:, k] != 0).astype(np.uint16) << np.uint16(k))
    return w


@dataclass
class ModuleOutput:
    """Output of one call. ``counts`` are the raw ADC codes (int16, ADC path only; for the
    averaged path ``None``), ``value`` = counts·scale + offset in SI (averaged path: the
    mean of the n sample values), ``temp_meas`` the module temperature sensor (°C),
    ``status`` the per-module status bits (``STATUS_*``), ``n`` the samples per row."""

    t: np.ndarray
    counts: np.ndarray | None
    value: np.ndarray
    temp_meas: np.ndarray
    status: np.ndarray
    n: int = 1

    def status_word(self) -> np.ndarray:
        return status_word(self.status)


def _seed_sequence(seed) -> np.random.SeedSequence:
    if isinstance(seed, np.random.SeedSequence):
        return seed
    if isinstance(seed, np.random.Generator):
        return np.random.SeedSequence(seed.integers(0, 2**63, size=4).tolist())
    if seed is None:
        raise ValueError("ModuleBank needs a seed (int, SeedSequence or Generator): every run is reproducible")
    return np.random.SeedSequence(seed)


def _perp_basis(n):
    """Two unit vectors completing the unit vector n to a right-handed orthonormal basis."""
    ref = np.eye(3)[int(np.argmin(np.abs(n)))]
    e1 = np.cross(n, ref)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    return e1, e2


class ModuleBank:
    """N single-axis modules of one kind.

    Args:
        kind: "gyro" or "accel".
        preset_params: :class:`~redins.sensors.presets.SensorParams`, a preset
            (:class:`~redins.sensors.presets.SensorPreset`, the table of that kind), or a
            preset name / TOML path.
        nominal_axes: (N, 3) nominal sensitivity axes in the instrument frame (normalised
            here unless already unit to 1e-12).
        seed: int, SeedSequence or numpy Generator (required: runs are reproducible).
        adc_rate: ADC sample rate (Hz); default: the preset's ``adc_rate_hz`` (1000).
        faults: list of :class:`~redins.sim.faults.Fault` (or dicts); faults of the other
            kind are ignored.
        ideal: perfect modules (no errors, no filter, no quantisation).

    At construction each module draws (stream "constants", fixed order): its actual axis
    (nominal tilted by a 2-D Gaussian misalignment of 1σ per component), turn-on bias,
    scale-factor error, nonlinearity coefficient, g-sensitivity vector (gyros), bias and
    scale-factor temperature coefficients, temperature-sensor offset.
    """

    def __init__(self, kind: str, preset_params, nominal_axes, seed, adc_rate: float | None = None,
                 faults: list[Fault] | None = None, ideal: bool = False):
        if kind not in ("gyro", "accel"):
            raise ValueError(f"kind must be 'gyro' or 'accel', got {kind!r}")
        self.kind = kind
        self.params: SensorParams = resolve_params(kind, preset_params)
        P = self.params
        ax = np.array(nominal_axes, dtype=float)
        if ax.ndim != 2 or ax.shape[1] != 3 or ax.shape[0] < 1:
            raise ValueError(f"nominal_axes must be (N, 3), got {ax.shape}")
        nrm = np.linalg.norm(ax, axis=1)
        if np.any(nrm < 1e-12) or not np.all(np.isfinite(ax)):
            raise ValueError("nominal_axes must be finite, non-zero vectors")
        # unit vectors (to 1e-12) are used exactly as given, others are normalised
        self.nominal_axes = np.where(np.abs(nrm - 1.0)[:, None] <= 1e-12, ax, ax / nrm[:, None])
        self.N = N = ax.shape[0]
        self.ideal = bool(ideal)
        self.adc_rate = float(P.adc_rate_hz if adc_rate is None else adc_rate)
        if not self.adc_rate > 0.0:
            raise ValueError("adc_rate must be positive")
        if P.filter_order > 0 and not P.filter_cutoff_hz < 0.5 * self.adc_rate:
            raise ConfigError(f"filter cut-off {P.filter_cutoff_hz} Hz is not below the Nyquist frequency "
                              f"of the {self.adc_rate} Hz ADC")
        self.dt = 1.0 / self.adc_rate

        root = _seed_sequence(seed)
        (self._ss_const, self._ss_slow, self._ss_white, self._ss_avg, self._ss_temp,
         self._ss_fault) = root.spawn(6)

        # ---- per-module constants ------------------------------------------------------
        g = np.random.default_rng(self._ss_const)
        u_mis = g.standard_normal((N, 2))
        u_b0 = g.standard_normal(N)
        u_sf = g.standard_normal(N)
        u_k2 = g.standard_normal(N)
        u_gs = g.standard_normal((N, 3))
        u_btc = g.standard_normal(N)
        u_stc = g.standard_normal(N)
        u_toff = g.standard_normal(N)
        axes = np.empty((N, 3))
        mis = np.empty(N)
        for k in range(N):
            n = self.nominal_axes[k]
            e1, e2 = _perp_basis(n)
            dvec = P.misalignment * (u_mis[k, 0] * e1 + u_mis[k, 1] * e2)
            th = float(np.linalg.norm(dvec))
            mis[k] = th
            axes[k] = n if th == 0.0 else math.cos(th) * n + math.sin(th) * dvec / th
        self.misalignment_vector = P.misalignment * u_mis  # (N, 2) tilt components, rad
        if self.ideal:
            self.axes = self.nominal_axes.copy()
            self.misalignment_rad = np.zeros(N)
            z = np.zeros(N)
            self.bias_turn_on = z.copy()
            self.scale_factor_error = z.copy()
            self.nonlinearity = z.copy()
            self.g_sensitivity = np.zeros((N, 3))
            self.bias_tempco = z.copy()
            self.scale_factor_tempco = z.copy()
            self.temp_offset = z.copy()
        else:
            self.axes = axes
            self.misalignment_rad = mis
            self.bias_turn_on = P.bias_turn_on * u_b0
            self.scale_factor_error = P.scale_factor * u_sf
            self.nonlinearity = (P.nonlinearity / P.range) * u_k2  # k2 in 1/u
            gsig = P.g_sensitivity if kind == "gyro" else 0.0
            self.g_sensitivity = gsig * u_gs
            self.bias_tempco = P.bias_tempco * u_btc
            self.scale_factor_tempco = P.scale_factor_tempco * u_stc
            self.temp_offset = P.temp_offset_c * u_toff
        self.sigma_white = np.full(N, 0.0 if self.ideal else P.white_density / math.sqrt(self.dt))

        # ---- ADC ---------------------------------------------------------------------------
        self.lsb = P.range * 2.0 / 2.0**P.adc_bits
        self.code_min = -(2 ** (P.adc_bits - 1))
        self.code_max = 2 ** (P.adc_bits - 1) - 1

        # ---- filter ------------------------------------------------------------------------
        d = 0 if self.ideal else P.filter_order
        self.filter_order = d
        if d == 0:
            b, a = np.array([1.0]), np.array([1.0])
        else:
            b, a = signal.butter(d, P.filter_cutoff_hz, btype="low", fs=self.adc_rate)
        self.filter_b, self.filter_a = np.asarray(b, float), np.asarray(a, float)
        bb = np.zeros(3)
        aa = np.zeros(3)
        bb[: b.size] = b
        aa[: a.size] = a
        self._bq = np.array([bb[0], bb[1], bb[2], aa[1], aa[2]])
        A = np.array([[-aa[1], 1.0], [-aa[2], 0.0]])[:d, :d]
        Bv = np.array([bb[1] - aa[1] * bb[0], bb[2] - aa[2] * bb[0]])[:d]
        self._A, self._B, self._C, self._D = A, Bv, np.array([1.0, 0.0])[:d], float(bb[0])
        if d:
            Pst = linalg.solve_discrete_lyapunov(A, np.outer(Bv, Bv))
            self._Lp = np.zeros((d, d))
            _chol_psd(np.ascontiguousarray(Pst), self._Lp)
            self._var_f = float(self._C @ Pst @ self._C + self._D**2)
        else:
            self._Lp = np.zeros((0, 0))
            self._var_f = 1.0
        kk = np.arange(3)
        self.group_delay_samples = float(np.sum(kk * bb) / np.sum(bb) - np.sum(kk * aa) / np.sum(aa))
        self._avg_cache: dict[int, tuple] = {}
        self._zbuf: np.ndarray | None = None  # scratch for the fast path's draws

        # ---- slow processes, temperature sensor noise, faults ------------------------------
        sig, taus = P.bias_components()
        if self.ideal:
            sig, taus, K = np.zeros(0), np.zeros(0), 0.0
        else:
            K = P.rate_random_walk
        self._slow = _SlowBias(sig, taus, K, N, self.dt, self._ss_slow)
        tn_active = (not self.ideal) and P.temp_noise_c > 0.0
        self._tgrid = _IidGrid(1.0 / P.temp_rate_hz, N, self._ss_temp, active=tn_active)
        self._temp_sig = 0.0 if self.ideal else P.temp_noise_c
        self._temp_res = 0.0 if self.ideal else P.temp_resolution_c
        self.faults = build_fault_table(kind, N, faults, self._ss_fault)
        self.reset()

    # ---------------------------------------------------------------------------------------
    @property
    def n_modules(self) -> int:
        return self.N

    @property
    def adc_scale(self) -> float:
        """SI units per ADC count (value = counts·adc_scale + adc_offset)."""
        return self.lsb

    @property
    def adc_offset(self) -> float:
        return 0.0

    @property
    def dither_ratio(self) -> np.ndarray:
        """σ of the filtered white noise at the ADC input / LSB, per module. The fast path
        treats quantisation as additive white noise (LSB²/12 per sample), faithful when
        this is ≳ 0.5 or when the input moves over several LSB within an epoch."""
        return self.sigma_white * math.sqrt(self._var_f) / self.lsb

    def reset(self) -> None:
        """Restart the run: the same constants, all processes and states from the start."""
        N = self.N
        self._rng_white = np.random.default_rng(self._ss_white)
        self._rng_avg = np.random.default_rng(self._ss_avg)
        self._slow.reset()
        self._tgrid.reset()
        self.faults.reset()
        self._zst = np.zeros((N, 2))
        self._init_done = np.zeros(N, dtype=np.bool_)
        self._last_code = np.zeros(N)
        self._have_last = np.zeros(N, dtype=np.bool_)
        self._t_last_adc = -math.inf
        self._sst = np.zeros((N, 2))
        self._avg_started = False
        self._avg_n = 0
        self._prev = np.zeros(N)
        self._have_prev = np.zeros(N, dtype=np.bool_)
        self._t_last_avg = -math.inf

    # ---------------------------------------------------------------------------------------
    def _inputs(self, x_inst, temp_c, t, aux_f):
        x = np.ascontiguousarray(np.asarray(x_inst, dtype=float))
        if x.ndim != 2 or x.shape[1] != 3:
            raise ValueError(f"x_inst must be (m, 3), got {x.shape}")
        m = x.shape[0]
        tt = np.ascontiguousarray(np.asarray(t, dtype=float).reshape(-1))
        if tt.shape[0] != m:
            raise ValueError(f"t must have {m} values, got {tt.shape[0]}")
        if m > 1 and not strictly_increasing(tt):
            raise ValueError("t must be strictly increasing")
        if temp_c is None:
            tc = np.full((1, 1), self.params.t_ref_c)
        else:
            tc = np.asarray(temp_c, dtype=float)
            if tc.ndim == 0:
                tc = tc.reshape(1, 1)
            elif tc.ndim == 1:
                if tc.shape[0] != m:
                    raise ValueError(f"temp_c (m,) must have {m} values, got {tc.shape}")
                tc = tc.reshape(m, 1)
            elif tc.ndim != 2 or tc.shape[0] not in (1, m) or tc.shape[1] not in (1, self.N):
                raise ValueError(f"temp_c must be (m,) or (m, {self.N}), got {tc.shape}")
            tc = np.ascontiguousarray(tc)
        if aux_f is None:
            aux = np.zeros((1, 3))
            has_aux = False
        else:
            aux = np.asarray(aux_f, dtype=float)
            if aux.ndim == 1:
                aux = aux.reshape(1, 3)
            if aux.ndim != 2 or aux.shape[1] != 3 or aux.shape[0] not in (1, m):
                raise ValueError(f"aux_f must be (m, 3), got {aux.shape}")
            aux = np.ascontiguousarray(aux)
            has_aux = self.kind == "gyro" and not self.ideal
        return x, tc, tt, aux, has_aux, m

    def _ideal_out(self, x, tc, tt, m, n):
        value = x @ self.nominal_axes.T
        counts = None
        if n == 1:
            counts = np.clip(np.rint(value / self.lsb), self.code_min, self.code_max).astype(np.int16)
        temp = np.ascontiguousarray(np.broadcast_to(tc, (m, self.N)), dtype=float).copy()
        return ModuleOutput(tt, counts, value, temp, np.zeros((m, self.N), np.uint8), n)

    def _error_model(self) -> tuple:
        """The kernels' ``em`` tuple (``module_model``): axes, scale factor, nonlinearity,
        turn-on bias, tempcos, T_ref, g-sensitivity, white-noise σ per ADC sample."""
        return (self.axes, self.scale_factor_error, self.nonlinearity, self.bias_turn_on,
                self.bias_tempco, self.scale_factor_tempco, float(self.params.t_ref_c),
                self.g_sensitivity, self.sigma_white)

    def _adc_tuple(self) -> tuple:
        """The kernels' ``adc`` tuple: LSB (SI units per count) and the end codes."""
        return (self.lsb, float(self.code_min), float(self.code_max))

    def _fault_tuple(self, frozen) -> tuple:
        """The kernels' ``flt`` tuple with the path's frozen values of stuck faults."""
        ft = self.faults
        return (ft.ftype, ft.fmod, ft.ft0, ft.ft1, ft.fmag, frozen)

    def _row_inputs(self, x, tc, aux, has_aux, tt, a, e) -> tuple:
        """The kernels' ``inp`` tuple of rows a..e (per-row temperatures and forces sliced,
        constant ones as given)."""
        return (x[a:e], tc[a:e] if tc.shape[0] > 1 else tc, aux[a:e] if aux.shape[0] > 1 else aux, has_aux,
                tt[a:e])

    def _grids(self, t_lo: float, t_hi: float) -> tuple[tuple, tuple]:
        """The kernels' ``slow`` and ``tsens`` tuples covering [t_lo, t_hi] (s)."""
        nodes, nj0 = self._slow.ensure(t_lo, t_hi)
        return ((self._slow.active, nodes, nj0, self._slow.dtn),
                (self._tgrid.active, *self._tgrid.ensure(t_lo, t_hi), self._tgrid.dtg, self.temp_offset,
                 self._temp_sig, self._temp_res))

    def _events(self, tt, width):
        ev_t, ev_m, ev_a = self.faults.spike_events(tt[0] - width, tt[-1])
        if ev_t.size == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
        idx = np.searchsorted(tt, ev_t, side="left")
        ok = idx < tt.size
        idx_c = np.minimum(idx, tt.size - 1)
        ok &= tt[idx_c] - width < ev_t
        idx, ev_m, ev_a = idx[ok], ev_m[ok], ev_a[ok]
        o = np.lexsort((ev_m, idx))
        return (np.ascontiguousarray(idx[o], dtype=np.int64), np.ascontiguousarray(ev_m[o], dtype=np.int64),
                np.ascontiguousarray(ev_a[o]))

    # ---------------------------------------------------------------------------------------
    def step(self, x_inst, temp_c=None, t=None, aux_f=None) -> ModuleOutput:
        """Simulate m ADC samples of every module.

        Args:
            x_inst: (m, 3) input over each ADC sample interval (its mean), instrument frame:
                rad/s (gyros) or specific force m/s² (accelerometers).
            temp_c: module temperatures °C, (m, N) or (m,) (all modules) or None (T_ref).
            t: (m,) sample times in s (end of each sample interval), strictly increasing
                and continuing the previous call.
            aux_f: (m, 3) specific force (m/s², instrument frame) for the gyros'
                g-sensitivity; ignored by accelerometers.
        Returns:
            :class:`ModuleOutput` with int16 ``counts`` (m, N), ``value`` = counts·LSB,
            ``temp_meas``, ``status``.
        """
        if t is None:
            raise ValueError("step needs the sample times t")
        x, tc, tt, aux, has_aux, m = self._inputs(x_inst, temp_c, t, aux_f)
        if self.ideal:
            return self._ideal_out(x, tc, tt, m, 1)
        N = self.N
        counts = np.zeros((m, N), np.int16)
        value = np.zeros((m, N))
        tmeas = np.zeros((m, N))
        status = np.zeros((m, N), np.uint8)
        if m == 0:
            return ModuleOutput(tt, counts, value, tmeas, status, 1)
        if tt[0] <= self._t_last_adc:
            raise ValueError("step: t must continue after the previous call's last time")
        d = self.filter_order
        em, adc, flt = self._error_model(), self._adc_tuple(), self._fault_tuple(self.faults.frozen)
        for a in range(0, m, _SUB):
            e = min(a + _SUB, m)
            ts = tt[a:e]
            slow, tsens = self._grids(ts[0], ts[-1])
            if not self._init_done.all():
                init_z = self._rng_white.standard_normal((N, max(d, 1)))
            else:
                init_z = np.zeros((N, max(d, 1)))
            z = normals(self._rng_white, (e - a, N))
            ev = (*self._events(ts, self.dt), _EPS_DT * self.dt)
            st = (self._bq, d, self._zst, self._init_done, init_z, self._Lp, self._last_code, self._have_last)
            _adc_kernel(self._row_inputs(x, tc, aux, has_aux, tt, a, e), z, em, slow, tsens, st, adc, flt, ev,
                        (counts[a:e], value[a:e], tmeas[a:e], status[a:e]))
            self._t_last_adc = float(ts[-1])
        return ModuleOutput(tt, counts, value, tmeas, status, 1)

    # ---------------------------------------------------------------------------------------
    def _avg_model(self, n: int):
        """Epoch-mean statistics of the filtered white noise for n samples per epoch, for
        unit input variance: Φ = A^n, Ψ (mean's dependence on the start state), Q the joint
        covariance of (end-state noise, mean noise)."""
        if n in self._avg_cache:
            return self._avg_cache[n]
        d = self.filter_order
        A, B, C, D = self._A, self._B, self._C, self._D
        if d == 0:
            Phi = np.zeros((0, 0))
            Psi = np.zeros(0)
            Q = np.array([[1.0 / n]])
        else:
            powB = np.empty((n, d))  # A^m B
            v = B.copy()
            for i in range(n):
                powB[i] = v
                v = A @ v
            cm = powB @ C  # C A^m B
            cum = np.concatenate(([0.0], np.cumsum(cm)))  # cum[r] = sum_{m<r}
            ll = np.arange(n)
            g = (D + cum[n - 1 - ll]) / n  # mean coefficient of input l
            f = powB[n - 1 - ll]  # end-state coefficient of input l
            G = np.column_stack((f, g))
            Q = G.T @ G
            Phi = np.linalg.matrix_power(A, n)
            Sp = np.zeros((d, d))
            Ak = np.eye(d)
            for _ in range(n):
                Sp += Ak
                Ak = A @ Ak
            Psi = (C @ Sp) / n
        Q = np.ascontiguousarray(Q)
        sq2 = self.lsb**2 / (12.0 * n)
        L = np.zeros((self.N, d + 1, d + 1))
        for k in range(self.N):
            Qk = self.sigma_white[k] ** 2 * Q
            Qk[d, d] += sq2
            _chol_psd(np.ascontiguousarray(Qk), L[k])
        # autocovariances of the epoch-mean noise (unit input variance), stationary
        if d:
            Pst = linalg.solve_discrete_lyapunov(self._A, np.outer(self._B, self._B))
            g0 = float(Q[d, d] + Psi @ Pst @ Psi)
            cs = Phi @ Pst @ Psi + Q[:d, d]  # Cov(s_(j+1), m_j)
            g1 = float(Psi @ cs)
            g2 = float(Psi @ Phi @ cs)
        else:
            g0, g1, g2 = float(Q[0, 0]), 0.0, 0.0
        bma = np.zeros((self.N, 2))
        ma1 = abs(g2) <= 1e-3 * g0
        for k in range(self.N):
            ga = self.sigma_white[k] ** 2 * g0 + sq2
            gb = self.sigma_white[k] ** 2 * g1
            if ga - 2.0 * abs(gb) < 0.0:
                ma1 = False
                continue
            rp, rm = math.sqrt(ga + 2.0 * gb), math.sqrt(ga - 2.0 * gb)
            bma[k] = 0.5 * (rp + rm), 0.5 * (rp - rm)
        out = (np.ascontiguousarray(Phi), np.ascontiguousarray(Psi), Q, L, sq2, ma1, bma,
               np.array([g0, g1, g2]))
        self._avg_cache[n] = out
        return out

    def step_averaged(self, x_inst, temp_c=None, t=None, aux_f=None, *, n: int) -> ModuleOutput:
        """Fast path: m epochs, each the average of n consecutive ADC samples, simulated
        directly with the statistics of the ADC path (see ``docs/sensors.md``).

        Args:
            x_inst: (m, 3) input averaged over each epoch (instrument frame, SI).
            temp_c: (m, N) / (m,) / None, °C per epoch.
            t: (m,) epoch end times = time of the epoch's last ADC sample (the samples of an
                epoch are at t − (n−1−i)/f_adc, i = 0..n−1); strictly increasing.
            aux_f: (m, 3) epoch-mean specific force for the gyros' g-sensitivity.
            n: ADC samples per epoch (≥ 1).
        Returns:
            :class:`ModuleOutput` with ``counts=None``, ``value`` the epoch means, ``n``.
        """
        if t is None:
            raise ValueError("step_averaged needs the epoch times t")
        n = int(n)
        if n < 1:
            raise ValueError("n must be >= 1")
        x, tc, tt, aux, has_aux, m = self._inputs(x_inst, temp_c, t, aux_f)
        if self.ideal:
            return self._ideal_out(x, tc, tt, m, n)
        N = self.N
        # every element is written by the kernels below (one per module and epoch)
        value = np.empty((m, N))
        tmeas = np.empty((m, N))
        status = np.empty((m, N), np.uint8)
        if m == 0:
            return ModuleOutput(tt, None, value, tmeas, status, n)
        if tt[0] <= self._t_last_avg:
            raise ValueError("step_averaged: t must continue after the previous call's last time")
        span = (n - 1) * self.dt
        d = self.filter_order
        Phi, Psi, Q, L, sq2, ma1, bma, gam = self._avg_model(n)
        if not self._avg_started:
            if ma1:
                self._sst[:, 0] = normals(self._rng_avg, N)
            elif d:
                z0 = normals(self._rng_avg, (N, d))
                self._sst[:, :d] = self.sigma_white[:, None] * (z0 @ self._Lp.T)
            self._avg_started = True
            self._avg_n = n
        elif n != self._avg_n:
            raise ValueError(f"step_averaged: n changed from {self._avg_n} to {n} within a run; call reset() first")
        nz = 1 if ma1 else d + 1
        em, adc, flt = self._error_model(), self._adc_tuple(), self._fault_tuple(self.faults.frozen_avg)
        ep = (n, self.dt)
        am = (d, ma1, bma, gam, Phi, Psi, Q, L, sq2, self.group_delay_samples, True)
        ast = (self._sst, self._prev, self._have_prev)
        for a in range(0, m, _SUB):
            e = min(a + _SUB, m)
            ts = tt[a:e]
            nodes, nj0 = self._slow.ensure(ts[0] - span, ts[-1])
            slow = (self._slow.active, nodes, nj0, self._slow.dtn)
            tsens = (self._tgrid.active, *self._tgrid.ensure(ts[0], ts[-1]), self._tgrid.dtg, self.temp_offset,
                     self._temp_sig, self._temp_res)
            # the draws go into a buffer kept across calls (the same numbers as a fresh
            # array of that shape: Generator fills ``out`` in C order)
            zb = self._zbuf
            if zb is None or zb.shape[0] < e - a or zb.shape[1:] != (N, nz):
                zb = self._zbuf = np.empty((min(_SUB, max(m, e - a)), N, nz))
            z = zb[: e - a]
            fill_normals(self._rng_avg, z)
            ev = (*self._events(ts, n * self.dt), _EPS_DT * self.dt)
            inp = self._row_inputs(x, tc, aux, has_aux, tt, a, e)
            out = (value[a:e], tmeas[a:e], status[a:e])
            if ma1 and flt[0].shape[0] == 0 and ev[0].shape[0] == 0:
                _avg_kernel_ma1(inp, z, ep, em, slow, tsens, bma, self.group_delay_samples, ast, adc, out)
            else:
                _avg_kernel(inp, z, ep, em, slow, tsens, am, ast, adc, flt, ev, out)
            self._t_last_avg = float(ts[-1])
        return ModuleOutput(tt, None, value, tmeas, status, n)


def make_imu(preset, gyro_axes, accel_axes, seed, adc_rate: float | None = None,
             faults: list[Fault] | None = None, ideal: bool = False) -> tuple[ModuleBank, ModuleBank]:
    """The gyro bank and the accelerometer bank of one sensor block from one preset
    (name, path or :class:`SensorPreset`) and one seed (split into two independent
    streams: gyro, accel). ``faults`` may mix both kinds."""
    pre = preset if isinstance(preset, SensorPreset) else load_sensor_preset(preset)
    sg, sa = _seed_sequence(seed).spawn(2)
    return (ModuleBank("gyro", pre, gyro_axes, sg, adc_rate=adc_rate, faults=faults, ideal=ideal),
            ModuleBank("accel", pre, accel_axes, sa, adc_rate=adc_rate, faults=faults, ideal=ideal))
