"""Real data in: autopilot logs and other layouts → the generic sensor log.

Readers (units and frames converted once, at this edge; see ``docs/real-data.md``):

* :func:`redins.io.readers.ulog.read_ulog` — PX4 ULog (``.ulg``, pyulog);
* :func:`redins.io.readers.dataflash.read_dataflash` — ArduPilot DataFlash (``.bin``, pymavlink);
* :func:`redins.io.readers.mapping.read_mapped` — CSV/Parquet of any layout described by a
  column-mapping TOML (names, units, frame).

Each returns a :class:`RealLog`: the IMU streams resampled onto one fixed epoch grid
(mean rate over each epoch, :mod:`redins.io.readers.resample`), every IMU instance as 3
single-axis sensors whose axes are the rows of R_kᵀ (R_k: the instance's sensor → body
rotation), so that K instances form one redundant block of 3·K axes ("matrix" geometry,
mounting identity: the instrument frame IS the body frame FRD); aiding samples placed at
their epochs; the log's own navigation solution as a reference table; an initial state.

:func:`read_raw` dispatches on the file type. The readers are pure I/O: the initial state
of a real log, its ``[nav]`` options and the entry points of ``redins nav`` for such logs
(``read_any``, ``load_any_log``) are the navigation stage's, in :mod:`redins.nav.reallog`;
the comparison with the log's own solution is in :mod:`redins.evaluation.realdata`.
"""

from __future__ import annotations

from pathlib import Path

from redins.core.errors import LogFormatError
from redins.io.readers.base import Instance, READER_SUFFIXES, RESAMPLING, RealLog, build_log
from redins.io.readers.dataflash import read_dataflash
from redins.io.readers.mapping import read_mapped
from redins.io.readers.ulog import read_ulog

__all__ = ["Instance", "RealLog", "build_log", "read_raw", "read_ulog", "read_dataflash", "read_mapped",
           "READER_SUFFIXES", "RESAMPLING"]


def read_raw(path: str | Path, **opts) -> RealLog:
    """Read a ULog, a DataFlash log or a mapped CSV/Parquet (``mapping=`` TOML, or
    ``LOG.mapping.toml`` next to the log) into a :class:`RealLog` on its epoch grid; the
    options go to the reader and to :func:`build_log` (``start=`` runs the navigation
    start, see :func:`redins.nav.reallog.read_any`)."""
    p = Path(path)
    if not p.exists():
        raise LogFormatError(f"{p}: file not found")
    suffix = p.suffix.lower()
    if suffix == ".ulg":
        return read_ulog(p, **opts)
    if suffix in (".bin", ".log"):
        return read_dataflash(p, **opts)
    mapping = opts.pop("mapping", None)
    if mapping is None and p.with_suffix(".mapping.toml").exists():
        mapping = p.with_suffix(".mapping.toml")
    if mapping is not None:
        return read_mapped(p, mapping, **opts)
    raise LogFormatError(f"{p}: unknown log format '{suffix}' (.ulg, .bin, or a CSV/Parquet with a mapping TOML)")
