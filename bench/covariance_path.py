"""Sample-path comparison of the navigation chain with the covariance analysis's recursion.

The covariance analysis (``redins.evaluation.covariance``) propagates the covariance of the
chain's error through a linear recursion: the filter's own transition and gains evaluated
along the truth, updates x ← x + k_X (h_yᵀ x + ε) with the aids' true errors ε. With no IMU
error in the simulator the chain's error is, to first order, a linear function of the aids'
error sample paths, so the same recursion driven by the *recorded* sample path of one seed
must reproduce the chain's error epoch by epoch; where the two part names the mismatch.

Per seed this runs the campaign's chain (its filter tuned from the campaign's preset, as
``campaign._chain_for`` builds it) on a simulator drawing ``--sim-preset`` (default: the
campaign's preset with every IMU error figure set to 0, written to a temporary file),
epoch block by epoch block, and records at each filter epoch (0.2 s) the chain's
navigation error, bias-type estimates and covariance, the estimate's ∫C dt and ∫fⁿ dt over
the interval, and the aids' errors: GNSS position (NED m) and velocity, the barometric
altitude the chain uses minus the truth, the magnetometer's heading residual with the
true attitude averaged over each 1-s update. Then it runs the recursion (plain numpy,
the filter's ``ekf._propagate`` and the analysis's ``covariance_kernels._gain``) from the
chain's state at the first filter epoch, in the variants

* ``truth``: the analysis (transition and gains along the truth, the magnetometer row
  averaged over the update's interval as ``Trajectory.hmag``);
* ``endrow``: the same with the magnetometer row at the interval's end (the analysis
  before 24 Dec);
* ``estimate``: the filter's covariance propagated with the chain's own ∫fⁿ dt (its
  estimated attitude and accelerometer-bias estimate), the rest as ``truth`` — the chain's
  gains; the navigation error itself still follows the transition along the truth;
* ``estimate-outage``: ``estimate`` only inside the GNSS outages;

each with the filter's velocity reset at GNSS epochs (P ← J P Jᵀ with the epoch's own
velocity correction, ``ekf.core._velocity_reset``), and prints the RMS over the seeds of
the navigation error at the last epoch (chain and each variant) and of each variant's
difference from the chain.

Usage (short-outage, 40 seeds of the pyramid, ≈ 25 s per seed on the loaded 2-core host)::

    PYTHONPATH=src python bench/covariance_path.py short-outage --config pyramid --seeds 0-39
    PYTHONPATH=src python bench/covariance_path.py short-outage --config orthogonal --seeds 3 --show 100,479.8,599.8

Only campaigns with the aids the analysis models (GNSS, baro, magnetometer) and a static
alignment. The IMU's errors are not in the recursion: with a ``--sim-preset`` that has them
their part shows as an unexplained difference.
"""

from __future__ import annotations

import argparse
import math
import re
import tempfile
from pathlib import Path

import numpy as np

from redins.core import earth
from redins.core.config import preset_path
from redins.core.rotations import quat_to_dcm_array
from redins.evaluation import campaign as cp
from redins.evaluation import covariance as cv
from redins.evaluation.covariance_kernels import _gain
from redins.nav import ekf as E
from redins.nav.chain import EpochBlock
from redins.nav.ekf import layout as L
from redins.nav.ekf.core import _velocity_reset
from redins.nav.ekf.propagate import N_KIN
from redins.nav.fusion import ls_fuse

NX = E.NX
_IMU_FIGURES = ("bias_turn_on_dph", "bias_instability_dph", "arw_dpsh", "rate_random_walk_dph_rth",
                "scale_factor_ppm", "nonlinearity_ppm_fs", "misalignment_mrad", "g_sensitivity_dps_per_g",
                "bias_tempco_dps_per_k", "scale_factor_tempco_ppm_per_k", "bias_turn_on_mg", "bias_instability_ug",
                "vrw_ug_rthz", "accel_random_walk_ug_rth", "bias_tempco_ug_per_k")
VARIANTS = ("truth", "endrow", "estimate", "estimate-outage")


def no_imu_error_preset(name: str, out: Path) -> Path:
    """The sensor preset ``name`` with every IMU error figure 0 (the ADC, ranges and
    thermal model kept), written to ``out``."""
    s = Path(preset_path("sensors", name)).read_text()
    for key in _IMU_FIGURES:
        s = re.sub(rf"^({key}\s*=\s*)[0-9.eE+-]+", r"\g<1>0.0", s, flags=re.M)
    out.write_text(s)
    return out


class _TunedAs:
    """A simulator seen with another preset: what ``campaign._initial`` and
    ``campaign._chain_for`` read to tune the filter and the alignment."""

    def __init__(self, sim, tuned):
        self._sim, self._tuned = sim, tuned

    def __getattr__(self, k):
        return getattr(self._tuned if k in ("preset", "preset_name") else self._sim, k)


def record(spec_sim, tuned_sim, config: str, seed_index: int) -> dict[str, np.ndarray]:
    """One seed of the chain, recorded at every filter epoch (see the module docstring)."""
    seed = spec_sim.first_seed + seed_index
    sim = cp._make_sims(spec_sim, seed, [config])[0]
    ps = _TunedAs(sim, tuned_sim)
    rate = sim.nav_rate
    k_start = int(round(cp.nav_start(spec_sim) * rate))
    n_ep = int(round(0.2 * rate))
    keys = ("t", "x", "est", "P", "tr", "gp", "gv", "hb", "hbt", "ci_e", "fn_e")
    rec: dict[str, list] = {k: [] for k in keys}
    mag_t, mag_r = [], []
    ch, prev_t = None, 0.0
    ci_acc, fn_acc = np.zeros(9), np.zeros(3)
    for blk in sim.blocks(spec_sim.chunk_s, with_adc=False, until=spec_sim.duration):
        t = blk.log["t"]
        cols = {c: v for c, v in blk.log.items() if c.startswith(("mag_", "baro_", "gnss_"))}
        kk = np.rint(t * rate).astype(np.int64)
        i = 0
        if ch is None:
            if kk[-1] <= k_start:
                continue
            i0 = int(np.searchsorted(kk, k_start))
            init, sg = cp._initial(spec_sim, ps, cols, blk, i0)
            ch = cp._chain_for(spec_sim, ps, init, sg)
            prev_t, i = float(init.t), i0 + 1
        tr = blk.truth
        while i < t.size:
            j = i
            while j < t.size and (kk[j] - k_start) % n_ep != 0:
                j += 1
            j = min(t.size, j + 1)
            sl = slice(i, j)
            dt = np.diff(np.concatenate([[prev_t], t[sl]]))
            prev_t = float(t[j - 1])
            acc = blk.imu[1][sl]
            aux = {c: v[sl] for c, v in cols.items()}
            est0 = ch.ekf.est.copy() if ch.ekf is not None else np.zeros(NX)
            nb = ch.process(EpochBlock(t[sl], dt, blk.imu[0][sl], acc, aux))
            # the filter's ∫C dt and ∫fⁿ dt over the interval, from its estimate
            f_b = ls_fuse(acc, sim.h_accel)[0] @ sim.mount.T
            Cq = quat_to_dcm_array(nb.nav[:, 6:10])
            ci_acc += (Cq * dt[:, None, None]).sum(axis=0).reshape(9)
            fn_acc += np.einsum("kij,kj->i", Cq, (f_b - est0[L.IBA:L.IBA + 3]) * dt[:, None])
            mx = aux.get("mag_x")
            if mx is not None and np.isfinite(mx).any():
                f = np.flatnonzero(np.isfinite(mx))
                m = np.column_stack([aux["mag_x"][f], aux["mag_y"][f], aux["mag_z"][f]])
                mag_r.append(np.einsum("kij,kj->ki", quat_to_dcm_array(tr.q[i + f]), m))
                mag_t.append(t[i + f])
            e = j - 1
            if (kk[e] - k_start) % n_ep == 0:
                nf = ch.ekf
                rec["t"].append(t[e])
                rec["x"].append(nf.x.copy())
                rec["est"].append(nf.est.copy())
                rec["P"].append(nf.P.copy())
                rec["ci_e"].append(ci_acc.copy())
                rec["fn_e"].append(fn_acc.copy())
                ci_acc[:], fn_acc[:] = 0.0, 0.0
                rec["tr"].append(np.concatenate([[tr.lat[e], tr.lon[e], tr.alt[e]], tr.vel_ned[e], tr.q[e]]))
                la = aux.get("gnss_lat")
                fix = la is not None and np.isfinite(la[-1])
                rec["gp"].append([math.radians(la[-1]), math.radians(aux["gnss_lon"][-1]), aux["gnss_alt"][-1]]
                                 if fix else [np.nan] * 3)
                rec["gv"].append([aux["gnss_vn"][-1], aux["gnss_ve"][-1], aux["gnss_vd"][-1]] if fix else [np.nan] * 3)
                hb = nb.extra.get("alt_baro")
                fb = np.flatnonzero(np.isfinite(np.asarray(hb))) if hb is not None else np.zeros(0, int)
                rec["hb"].append(float(hb[fb[-1]]) if fb.size else np.nan)
                rec["hbt"].append(float(tr.alt[i + fb[-1]]) if fb.size else np.nan)
            i = j
    out = {k: np.asarray(v) for k, v in rec.items()}
    out["mag_t"] = np.concatenate(mag_t)
    out["mag_r"] = np.concatenate(mag_r) * ch.ekf.par[L.K_MAGSC]
    return out


def chain_error(rec) -> np.ndarray:
    """The chain's y = [δr (NED m, estimate − truth), δv, φ (C ≈ (I + [φ×])Ĉ), its 16
    bias-type estimates] per recorded epoch."""
    x, tr = rec["x"], rec["tr"]
    y = np.zeros((x.shape[0], NX))
    for j in range(x.shape[0]):
        lat, alt = tr[j, 0], tr[j, 2]
        rm, rn = earth.radii(lat, 0)
        y[j, 0] = (x[j, 0] - lat) * (rm + alt)
        y[j, 1] = (x[j, 1] - tr[j, 1]) * (rn + alt) * math.cos(lat)
        y[j, 2] = -(x[j, 2] - alt)
    y[:, 3:6] = x[:, 3:6] - tr[:, 3:6]
    D = np.einsum("kij,klj->kil", quat_to_dcm_array(tr[:, 6:10]), quat_to_dcm_array(x[:, 6:10]))
    y[:, 6] = 0.5 * (D[:, 2, 1] - D[:, 1, 2])
    y[:, 7] = 0.5 * (D[:, 0, 2] - D[:, 2, 0])
    y[:, 8] = 0.5 * (D[:, 1, 0] - D[:, 0, 1])
    y[:, 9:] = rec["est"][:, 9:]
    return y


def aid_errors(rec, bn) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(GNSS position error NED m, velocity error m/s, barometric altitude − truth m, the
    magnetometer's mean heading residual with the true attitude over each 1-s update, rad)."""
    tr = rec["tr"]
    n = tr.shape[0]
    egp = np.full((n, 3), np.nan)
    for j in np.flatnonzero(np.isfinite(rec["gp"][:, 0])):
        lat, alt = tr[j, 0], tr[j, 2]
        rm, rn = earth.radii(lat, 0)
        egp[j] = [(rec["gp"][j, 0] - lat) * (rm + alt), (rec["gp"][j, 1] - tr[j, 1]) * (rn + alt) * math.cos(lat),
                  -(rec["gp"][j, 2] - alt)]
    res = np.arctan2(rec["mag_r"][:, 1], rec["mag_r"][:, 0]) - math.atan2(bn[1], bn[0])
    res = (res + np.pi) % (2 * np.pi) - np.pi
    emag = np.full(n, np.nan)
    for j in range(n):
        sel = (rec["mag_t"] > rec["t"][j] - 1.0 + 1e-6) & (rec["mag_t"] <= rec["t"][j] + 1e-6)
        if sel.any():
            emag[j] = res[sel].mean()
    return egp, rec["gv"] - tr[:, 3:6], rec["hb"] - rec["hbt"], emag


def recursion(rec, traj, par, model, y0, eps, variant: str, outages) -> np.ndarray:
    """The linear recursion from the first recorded epoch (state y0, the chain's P there),
    driven by the aid errors eps; returns y per epoch."""
    egp, egv, eb, emag = eps
    n = rec["t"].size
    Pf = np.ascontiguousarray(rec["P"][0].copy())
    y = np.zeros((n, NX))
    y[0] = yy = y0.copy()
    acc, acc_e = np.zeros(L.N_ACC), np.zeros(L.N_ACC)
    A, Phi = np.empty((L.NCORE, L.NCORE)), np.empty((L.NCORE, L.NCORE))
    Mw, dg = np.empty((N_KIN, NX)), np.ones(NX)
    idx, h, ph, k = np.zeros(8, dtype=np.int64), np.zeros(8), np.empty(NX), np.empty(NX)
    bN, bE, bD = traj.bn
    bH2 = bN * bN + bE * bE
    ti = np.searchsorted(traj.t, rec["t"] - 1e-6)
    t_last = rec["t"][0]
    for j in range(1, n):
        jt = ti[j]
        tj = rec["t"][j]
        acc[:] = 0.0
        acc[L.A_T] = traj.T[jt]
        acc[L.A_FN:L.A_FN + 3] = traj.fn[jt]
        acc[L.A_C:L.A_C + 9] = traj.ci[jt]
        est = np.zeros(NX)
        own = variant == "estimate" or (variant == "estimate-outage" and any(lo <= tj <= hi for lo, hi in outages))
        if own:
            E._propagate(np.eye(NX), traj.x[jt], est, acc, par, model, A, Phi, Mw, dg)
            phi_t = Phi.copy()
            acc_e[:] = acc
            acc_e[L.A_FN:L.A_FN + 3] = rec["fn_e"][j]
            E._propagate(Pf, np.ascontiguousarray(traj.x[jt]), rec["est"][j - 1].copy(), acc_e, par, model, A, Phi,
                         Mw, dg)
            Phi[:] = phi_t
        else:
            E._propagate(Pf, traj.x[jt], est, acc, par, model, A, Phi, Mw, dg)
        yy[:9] = Phi[:9, :9] @ yy[:9] - Phi[:9, 9:15] @ yy[9:15]
        yy[15:] *= dg[15:]
        dx = np.zeros(NX)

        def update(ii, hh, r, hy, e):
            idx[:len(ii)], h[:len(ii)] = ii, hh
            _gain(Pf, idx, h, len(ii), r, ph, k)
            nu = hy @ yy + e
            kx = k.copy()
            kx[:9] *= -1.0
            yy[:] += kx * nu
            dx[:] += k * nu

        fix = np.isfinite(egp[j, 0])
        if fix:
            for a in range(3):
                hy = np.zeros(NX)
                hy[a] = hy[L.IGP + a] = 1.0
                update([L.IR + a, L.IGP + a], [1.0, -1.0], par[L.K_GP_W + a] ** 2, hy, -egp[j, a])
            gap, t_last = tj - t_last, tj
            infl = max(1.0, 2.0 * par[L.K_GV_TAU] / gap) if par[L.K_GV_TAU] > 0 and gap > 0 else 1.0
            for a in range(3):
                hy = np.zeros(NX)
                hy[3 + a] = 1.0
                update([L.IV + a], [1.0], par[L.K_GV_W + a] ** 2 + par[L.K_GV_GM + a] ** 2 * infl, hy, -egv[j, a])
        if np.isfinite(eb[j]):
            hy = np.zeros(NX)
            hy[2], hy[L.IBB] = -1.0, 1.0
            update([L.IR + 2, L.IBB], [-1.0, -1.0], par[L.K_BARO] ** 2, hy, -eb[j])
        if traj.mag[jt] > 0 and np.isfinite(emag[j]):
            if variant == "endrow":
                C = quat_to_dcm_array(traj.x[jt, 6:10][None, :])[0]
                hm = (bN * C[1] - bE * C[0]) / bH2
            else:
                hm = traj.hmag[jt, :3]
            h0, h1 = bN * bD / bH2, bE * bD / bH2
            hy = np.zeros(NX)
            hy[6], hy[7], hy[8], hy[L.IHI:L.IHI + 3], hy[L.IDD] = h0, h1, -1.0, -hm, -1.0
            update([L.IA, L.IA + 1, L.IA + 2, L.IHI, L.IHI + 1, L.IHI + 2, L.IDD], [h0, h1, -1.0, *hm, 1.0],
                   par[L.K_MAG] ** 2 / bH2 / traj.mag_n, hy, emag[j])
        if fix and par[L.K_VRST] > 0.0:
            _velocity_reset(Pf, dx)
        y[j] = yy
    return y


def _seeds(s: str) -> list[int]:
    out = []
    for part in s.split(","):
        a, _, b = part.partition("-")
        out += list(range(int(a), int(b or a) + 1))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("campaign")
    ap.add_argument("--config", default="pyramid")
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--sim-preset", default=None, help="the simulator's sensor preset (default: the campaign's, "
                    "every IMU error figure 0)")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--show", default="", help="times (s) at which to print the first seed's errors")
    ap.add_argument("--at", type=float, default=None, help="time (s) of the RMS summary (default: the last epoch)")
    ap.add_argument("--save", default=None, help="directory for per-seed rows at that time (.npy)")
    a = ap.parse_args()
    variants = a.variants.split(",")
    spec = cp.load_campaign(a.campaign)
    config = cp.canonical_config(a.config)
    traj, tuned = cv.build_trajectory(spec, config)
    tmp = tempfile.TemporaryDirectory()
    pre = a.sim_preset or str(no_imu_error_preset(str(tuned.preset_name), Path(tmp.name) / "no-imu-error.toml"))
    spec_sim = cp.load_campaign(a.campaign, preset=pre)
    par, model, _, _ = cv.chain_filter(spec, tuned, traj)
    scn = cp.campaign_scenario(spec)
    outages = np.asarray(scn.gnss.get("outages", []) if isinstance(scn.gnss, dict) else [], float).reshape(-1, 2)
    ends = {v: [] for v in ("chain",) + tuple(variants)}
    for si, s in enumerate(_seeds(a.seeds)):
        rec = record(spec_sim, tuned, config, s)
        yc = chain_error(rec)
        eps = aid_errors(rec, traj.bn)
        ys = {v: recursion(rec, traj, par, model, yc[0], eps, v, outages) for v in variants}
        je = -1 if a.at is None else int(np.argmin(np.abs(rec["t"] - a.at)))
        ends["chain"].append(yc[je])
        for v in variants:
            ends[v].append(ys[v][je])
        print(f"seed {s}: north error at {rec['t'][je]:.1f} s: chain {yc[je, 0]:.1f} m, "
              + ", ".join(f"{v} {ys[v][je, 0]:.1f}" for v in variants), flush=True)
        if si == 0 and a.show:
            for tq in (float(x) for x in a.show.split(",")):
                j = int(np.argmin(np.abs(rec["t"] - tq)))
                for nm, yv in (("chain", yc),) + tuple(ys.items()):
                    print(f"  t {rec['t'][j]:6.1f} {nm:16s} δr N/E/D {yv[j, 0]:8.2f} {yv[j, 1]:8.2f} {yv[j, 2]:6.2f} m"
                          f"  φ {yv[j, 6] * 1e3:6.2f} {yv[j, 7] * 1e3:6.2f} {yv[j, 8] * 1e3:6.2f} mrad  b̂_g "
                          + " ".join(f"{b:6.1f}" for b in np.degrees(yv[j, 9:12]) * 3600.0) + " °/h")
        if a.save:
            Path(a.save).mkdir(parents=True, exist_ok=True)
            np.save(Path(a.save) / f"{config}_{s}.npy", np.array([ends[v][-1] for v in ends]))
    E_ = {v: np.array(x) for v, x in ends.items()}
    when = "the last epoch" if a.at is None else f"t = {a.at:g} s"
    print(f"\n{config}, {len(E_['chain'])} seeds, at {when}: RMS of the error (north, east, horizontal m; tilt N/E, "
          "heading mrad; b̂_g x/y/z °/h) and of each variant's difference from the chain")

    def rms(x):
        return np.sqrt(np.mean(x ** 2, axis=0))

    for v, e in E_.items():
        d = e - E_["chain"]
        for lab, z in (("error", e), ("− chain", d)):
            if v == "chain" and lab != "error":
                continue
            print(f"  {v:16s} {lab:8s} N {rms(z[:, 0]):7.1f} E {rms(z[:, 1]):7.1f} H {rms(np.hypot(z[:, 0], z[:, 1])):7.1f}"
                  f"  φ {rms(z[:, 6]) * 1e3:6.2f} {rms(z[:, 7]) * 1e3:6.2f} {rms(z[:, 8]) * 1e3:6.2f}  b̂_g "
                  + " ".join(f"{b:6.2f}" for b in np.degrees(rms(z[:, 9:12])) * 3600.0))


if __name__ == "__main__":
    main()
