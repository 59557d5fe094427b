"""Slow random processes of the module bank on fixed time grids (chunk-independent).

The bias instability (a sum of Gauss-Markov processes) plus the bias random walk per
module, and the i.i.d. normals of the temperature sensors, each drawn from its own stream
in fixed blocks on a fixed time grid, so that any split of a run into calls sees the same
values at the same times (SI units: u = rad/s or m/s² per module, s).
"""

from __future__ import annotations

import math

from redins._jit import njit
import numpy as np

from redins.sim.rng import normals

_BLOCK_LOG2 = 10  # slow-process block = 2**10 base nodes
_PL_TINY = 1e-12
"""An averaging interval shorter than this fraction of a node spacing is a point."""
_TEMP_BLOCK = 1024
"""Rows per block of the temperature-sensor noise grid."""


@njit(cache=True, nogil=True)
def _slow_block(state, rw, phi, qd, steps, rw_step, rw_q, z, out):
    """One block of base nodes of the slow bias: the sum of Gauss-Markov components and a
    random walk, each drawn on its own coarse grid (steps base nodes) and linearly
    interpolated onto the base grid. ``state`` (N, M) and ``rw`` (N,) hold the values at
    the block start and are advanced to the block end. z: (N, n_draws) normals."""
    B = out.shape[0]
    N = out.shape[1]
    M = phi.shape[0]
    for k in range(N):
        for b in range(B):
            out[b, k] = 0.0
        c = 0
        for i in range(M):
            st = steps[i]
            v0 = state[k, i]
            for g in range(B // st):
                v1 = phi[i] * v0 + qd[i] * z[k, c]
                c += 1
                for r in range(st):
                    out[g * st + r, k] += v0 + (v1 - v0) * (r / st)
                v0 = v1
            state[k, i] = v0
        if rw_q > 0.0:
            v0 = rw[k]
            for g in range(B // rw_step):
                v1 = v0 + rw_q * z[k, c]
                c += 1
                for r in range(rw_step):
                    out[g * rw_step + r, k] += v0 + (v1 - v0) * (r / rw_step)
                v0 = v1
            rw[k] = v0


@njit(cache=True, nogil=True)
def _pl_at(nodes, j0, dtn, tt, k):
    """Piecewise-linear slow value of module k at time tt (nodes at (j0 + r)·dtn)."""
    s = tt / dtn
    jj = math.floor(s)
    fr = s - jj
    r = int(jj) - j0
    return nodes[r, k] + (nodes[r + 1, k] - nodes[r, k]) * fr


@njit(cache=True, nogil=True)
def _pl_mean(nodes, j0, dtn, a, b, k):
    """Mean of the piecewise-linear slow value of module k over [a, b]."""
    if b - a <= _PL_TINY * dtn:
        return _pl_at(nodes, j0, dtn, 0.5 * (a + b), k)
    ja = int(math.floor(a / dtn))
    jb = int(math.floor(b / dtn))
    if ja == jb:
        return _pl_at(nodes, j0, dtn, 0.5 * (a + b), k)
    acc = 0.0
    lo = a
    for j in range(ja, jb + 1):
        hi = min(b, (j + 1) * dtn)
        if hi > lo:
            acc += (hi - lo) * _pl_at(nodes, j0, dtn, 0.5 * (lo + hi), k)
        lo = hi
    return acc / (b - a)


class _SlowBias:
    """Bias instability (sum of Gauss-Markov processes) + bias random walk, per module, on
    base nodes j·dtn, generated in blocks of 2**10 nodes from a dedicated stream."""

    def __init__(self, sig, taus, K, n_modules, min_dt, rng_seed):
        self.N = n_modules
        self.sig = np.asarray(sig, float)
        self.taus = np.asarray(taus, float)
        self.K = float(K)
        self.active = self.sig.size > 0 or self.K > 0.0
        self.B = 2**_BLOCK_LOG2
        if self.sig.size:
            dtn = min(float(self.taus.min()) / 10.0, 1.0)
        else:
            dtn = 1.0
        self.dtn = max(dtn, min_dt)
        st = []
        for T in self.taus:
            p = int(math.floor(math.log2(max(T / (10.0 * self.dtn), 1.0))))
            st.append(2 ** min(max(p, 0), _BLOCK_LOG2))
        self.steps = np.array(st, dtype=np.int64)
        self.phi = np.exp(-self.steps * self.dtn / np.maximum(self.taus, 1e-300))
        self.qd = self.sig * np.sqrt(np.maximum(1.0 - self.phi**2, 0.0))
        prw = int(math.floor(math.log2(max(10.0 / self.dtn, 1.0))))
        self.rw_step = 2 ** min(max(prw, 0), _BLOCK_LOG2)
        self.rw_q = self.K * math.sqrt(self.rw_step * self.dtn)
        self.n_draws = int(np.sum(self.B // self.steps)) + (self.B // self.rw_step if self.K > 0 else 0)
        self._seed = rng_seed
        self.reset()

    def reset(self):
        self.rng = np.random.default_rng(self._seed)
        self.nodes = np.zeros((0, self.N))
        self.j0 = None
        self.state = None
        self.rw = None

    def ensure(self, t_lo: float, t_hi: float):
        """Nodes covering [t_lo, t_hi]: (nodes, index of the first row)."""
        if not self.active:
            return np.zeros((2, self.N)), 0
        j_lo = int(math.floor(t_lo / self.dtn))
        j_hi = int(math.floor(t_hi / self.dtn)) + 1
        if self.j0 is None:
            self.j0 = (j_lo // self.B) * self.B
            self.state = self.sig[None, :] * self.rng.standard_normal((self.N, self.sig.size))
            self.rw = np.zeros(self.N)
        self.nodes, self.j0 = _extend_grid(self.nodes, self.j0, j_lo, j_hi, self.B, self._block, "slow bias")
        return self.nodes, self.j0

    def _block(self):
        out = np.empty((self.B, self.N))
        zz = normals(self.rng, (self.N, self.n_draws))
        _slow_block(self.state, self.rw, self.phi, self.qd, self.steps, self.rw_step, self.rw_q, zz, out)
        return out


def _extend_grid(data, j0, j_lo, j_hi, B, new_block, what):
    """Rows j0.. of a chunk-independent grid of draws, extended block by block (B rows
    from ``new_block()``) to cover j_hi and trimmed to start at j_lo (the next call starts
    at or after it). Returns (rows, index of the first row)."""
    if j_lo < j0:
        raise ValueError(f"ModuleBank: time went backwards ({what} already discarded)")
    blocks = [data]
    have = j0 + data.shape[0]
    while have <= j_hi:
        blocks.append(new_block())
        have += B
    if len(blocks) > 1:
        data = np.concatenate(blocks, axis=0)
    cut = j_lo - j0
    if cut > 0:
        data = data[cut:]
        j0 = j_lo
    return data, j0


class _IidGrid:
    """iid standard normals per module on the grid j·dtg (temperature-sensor noise)."""

    def __init__(self, dtg, n_modules, rng_seed, active=True):
        self.dtg = float(dtg)
        self.N = n_modules
        self.active = active
        self.B = _TEMP_BLOCK
        self._seed = rng_seed
        self.reset()

    def reset(self):
        self.rng = np.random.default_rng(self._seed)
        self.vals = np.zeros((0, self.N))
        self.j0 = None

    def ensure(self, t_lo, t_hi):
        if not self.active:
            return np.zeros((1, self.N)), 0
        j_lo = int(math.floor(t_lo / self.dtg))
        j_hi = int(math.floor(t_hi / self.dtg))
        if self.j0 is None:
            self.j0 = (j_lo // self.B) * self.B
        self.vals, self.j0 = _extend_grid(self.vals, self.j0, j_lo, j_hi, self.B,
                                          lambda: normals(self.rng, (self.B, self.N)),
                                          "temperature noise")
        return self.vals, self.j0


# --------------------------------------------------------------------------------------
# the bank
# --------------------------------------------------------------------------------------
