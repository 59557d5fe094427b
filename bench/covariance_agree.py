"""The covariance analysis of one source tree against another's: paper-outage (or the campaign
given), both configurations, every source group, compared element by element.

    python bench/covariance_agree.py dump OUT.npz [CAMPAIGN]     # with this tree's redins
    python bench/covariance_agree.py compare OLD.npz NEW.npz

``dump`` stores, per configuration, every group's navigation-error covariance P (G, m, 9, 9),
its barometric error variance vb (G, m) and the filter's own P_f; ``compare`` prints the worst
difference of every group's P_ij against the total's √(P_ii P_jj) (the σ tables and the budget
shares are functions of these), of vb against the total vb, and of P_f, and fails (exit 1)
above 1e-9."""

from __future__ import annotations

import sys
import time

import numpy as np


def dump(path: str, campaign: str = "paper-outage") -> None:
    from redins.evaluation.campaign import load_campaign
    from redins.evaluation.covariance import analyse

    spec = load_campaign(campaign)
    out = {}
    c0 = time.process_time()
    for c in ("orthogonal", "pyramid"):
        r = analyse(spec, c)
        out[f"{c}_P"], out[f"{c}_vb"], out[f"{c}_Pf"] = r.P, r.vb, r.Pf
        out[f"{c}_groups"] = np.array(r.groups)
    print(f"analyse, both configurations: {time.process_time() - c0:.2f} CPU-s")
    np.savez(path, **out)


def compare(old: str, new: str, tol: float = 1e-9) -> int:
    a, b = np.load(old), np.load(new)
    worst = 0.0
    for c in ("orthogonal", "pyramid"):
        assert list(a[f"{c}_groups"]) == list(b[f"{c}_groups"]), "group lists differ"
        Pa, Pb = a[f"{c}_P"], b[f"{c}_P"]
        tot = Pa.sum(axis=0)
        d = np.sqrt(np.maximum(np.diagonal(tot, axis1=1, axis2=2), 1e-300))
        scale = d[:, :, None] * d[:, None, :]
        rel = np.abs(Pb - Pa) / scale[None]
        vb_tot = a[f"{c}_vb"].sum(axis=0)
        rvb = np.abs(b[f"{c}_vb"] - a[f"{c}_vb"]) / np.maximum(vb_tot, 1e-300)[None]
        rpf = np.abs(b[f"{c}_Pf"] - a[f"{c}_Pf"]).max()
        g = int(np.unravel_index(np.argmax(rel), rel.shape)[0])
        print(f"{c}: P worst {rel.max():.2e} of the total (group '{a[f'{c}_groups'][g]}'), "
              f"diagonal worst {np.max(np.diagonal(rel, axis1=2, axis2=3)):.2e}, vb worst {rvb.max():.2e}, "
              f"P_f max |diff| {rpf:.2e}")
        worst = max(worst, rel.max(), rvb.max())
    print(f"worst difference: {worst:.2e} of the total variance (tolerance {tol:g})")
    return 0 if worst <= tol else 1


if __name__ == "__main__":
    if sys.argv[1] == "dump":
        dump(*sys.argv[2:])
    else:
        sys.exit(compare(sys.argv[2], sys.argv[3]))
