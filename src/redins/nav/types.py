"""The data types that flow between the navigation stages: the initial state, a block of
epochs into the chain and a block of navigation epochs out of it.

They live here, below every stage module, so that the preprocessor, the alignment and
the chain share them without importing one another (``nav.chain`` re-exports them)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["InitialState", "EpochBlock", "NavBlock"]


@dataclass
class InitialState:
    """Navigation state at the first epoch: rad, m, m/s, q_b→n."""

    t: float
    lat: float
    lon: float
    alt: float
    vel: np.ndarray
    q: np.ndarray


@dataclass
class EpochBlock:
    """A block of consecutive epochs (engineering units, SI).

    t (m,) end time of each epoch, s; dt (m,) epoch length, s; gyro (m,Ng) mean rate
    rad/s; accel (m,Na) mean specific force m/s²; aux: optional per-epoch columns of the
    generic log (NaN where no sample), e.g. ``baro_p`` Pa.
    """

    t: np.ndarray
    dt: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    aux: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.t.shape[0])


@dataclass
class NavBlock:
    """Navigation epochs: t (m,), nav (m,10) [lat, lon, alt, vn, ve, vd, q] and extra
    output columns (``alt_baro``, ``fdi``, ``sigma_*``)."""

    t: np.ndarray
    nav: np.ndarray
    extra: dict[str, np.ndarray] = field(default_factory=dict)
