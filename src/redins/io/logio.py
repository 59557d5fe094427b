"""Files at the edge of the pipeline: the generic sensor log, its TOML sidecar and the
navigation output table (schemas in ``shared/CONVENTIONS.md``).

A log is CSV or Parquet, one row per epoch: ``t`` (s, strictly increasing),
``gyro_1..N`` (rad/s, mean over the epoch), ``accel_1..N`` (m/s², mean specific force),
optional aiding columns. Readers validate and raise :class:`LogFormatError` naming the
file, the column and the reason; NaN means "no sample this epoch".
"""

from __future__ import annotations

import difflib
import os
import re
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TYPE_CHECKING

import numpy as np
import tomli_w
from pydantic import BaseModel, ConfigDict, Field, model_validator

from redins.core.aids import log_columns
from redins.core.config import load_toml, validate
from redins.core.errors import ConfigError, LogFormatError
from redins.core.rotations import quat_to_euler_array
from redins.geometry import axes as geometry
from redins.io import prefetch
from redins.core import lazy

pa = lazy.module("pyarrow")
pd = lazy.module("pandas")
pq = lazy.module("pyarrow.parquet")

if TYPE_CHECKING:  # for type checkers; at run time pd is the lazy module above (≈ 0.4 s to import, CSV and DataFrame paths only)
    import pandas as pd

AUX_COLUMNS = log_columns()
"""Aid columns a generic log may carry (``redins.core.aids``: measurement columns, then the
per-fix accuracies and the baro temperature)."""


class InitialSection(BaseModel):
    """``[initial]`` of a sidecar: state at the first row's time (degrees, m, m/s).

    Attributes
    ----------
    lat : float
        Geodetic latitude, deg, in [−90, 90].
    lon : float
        Longitude, deg, in [−180, 360].
    alt : float, default 0
        Height above the WGS84 ellipsoid, m.
    vn, ve, vd : float, default 0
        Velocity in NED, m/s.
    roll, heading : float, default 0
        Attitude angles, deg.
    pitch : float, default 0
        Pitch, deg, in [−90, 90].
    align : bool, default False
        Align the attitude from the data instead of using roll/pitch/heading.
    align_s : float, default 10
        Longest rest window the alignment uses, s (> 0).
    sigma_roll, sigma_pitch, sigma_heading : float, optional
        1σ of the initial attitude angles, deg (> 0); None: not given.
    """

    model_config = ConfigDict(extra="forbid", defer_build=True)  # validator built on first use (start-up)
    lat: float = Field(ge=-90.0, le=90.0)
    lon: float = Field(ge=-180.0, le=360.0)
    alt: float = 0.0
    vn: float = 0.0
    ve: float = 0.0
    vd: float = 0.0
    roll: float = 0.0
    pitch: float = Field(0.0, ge=-90.0, le=90.0)
    heading: float = 0.0
    align: bool = False
    align_s: float = Field(10.0, gt=0.0)
    sigma_roll: float | None = Field(None, gt=0.0, description="1σ of the initial roll, deg")
    sigma_pitch: float | None = Field(None, gt=0.0, description="1σ of the initial pitch, deg")
    sigma_heading: float | None = Field(None, gt=0.0, description="1σ of the initial heading, deg")


DEFAULT_PRESET = "consumer"
"""The sensor preset of every file path (generic, mapped, ULog, DataFlash) when neither the
sidecar's ``[nav] preset`` nor ``--preset`` names one: logs made by others come from
autopilot-class MEMS far more often than from the paper's industrial class."""


class NavSection(BaseModel):
    """``[nav]`` of a sidecar: options of the navigation chain.

    Other keys are allowed and kept (``model_extra``) as further chain options.

    Attributes
    ----------
    earth : str, default "wgs84"
        Earth model: ``"wgs84"`` or ``"sphere"`` (``"spherical"``), any case.
    coning : bool, default True
        Coning correction of the strapdown attitude update.
    baro_tau : float or None, default 30
        Baro-inertial loop time constant, s.
    fdi : bool, default True
        Fault detection and isolation on.
    preset : str, default :data:`DEFAULT_PRESET`
        Sensor preset of the log's instruments.
    fusion : str, default "ls"
        Block 1 fusion (``ls``, ``wls``, ``kalman``; ``docs/chain.md``).
    """

    model_config = ConfigDict(extra="allow")
    earth: str = "wgs84"
    coning: bool = True
    baro_tau: float | None = Field(30.0, description="baro-inertial loop time constant, s")
    fdi: bool = True
    preset: str = DEFAULT_PRESET
    fusion: str = "ls"

    @model_validator(mode="after")
    def _earth_known(self):
        if self.earth.lower() not in ("wgs84", "sphere", "spherical"):
            raise ValueError(f"earth must be 'wgs84' or 'sphere', not '{self.earth}'")
        return self


class _Noise(BaseModel):
    model_config = ConfigDict(extra="forbid", defer_build=True)  # validator built on first use (start-up)


class GnssNoise(_Noise):
    """``[gnss]``: what the user knows of the receiver's noise (1σ).

    Attributes
    ----------
    sigma_h_m : float, optional
        Horizontal position noise, m (> 0).
    sigma_v_m : float, optional
        Vertical position noise, m (> 0).
    sigma_vel_mps : float, optional
        Velocity noise per axis, m/s (> 0).
    vel_latency_s : float, optional
        Latency of the velocity fixes, s (0-2): each is the velocity this long before its
        time tag (given, it replaces ``redins nav``'s measurement from the fixes).
    """

    sigma_h_m: float | None = Field(None, gt=0.0, description="horizontal position, m")
    sigma_v_m: float | None = Field(None, gt=0.0, description="vertical position, m")
    sigma_vel_mps: float | None = Field(None, gt=0.0, description="velocity per axis, m/s")
    vel_latency_s: float | None = Field(None, ge=0.0, le=2.0, description="latency of the velocity, s: "
                                        "each velocity fix is the velocity this long before its time tag")


class BaroNoise(_Noise):
    """``[baro]``: the barometric altimeter's noise (1σ).

    Attributes
    ----------
    sigma_m : float, optional
        Altitude noise, m (> 0).
    """

    sigma_m: float | None = Field(None, gt=0.0, description="``[baro]``: altitude noise 1σ, m")


class MagNoise(_Noise):
    """``[mag]``: the magnetometer's noise (1σ).

    Attributes
    ----------
    sigma_ut : float, optional
        Noise per axis, µT (> 0).
    """

    sigma_ut: float | None = Field(None, gt=0.0, description="``[mag]``: noise 1σ per axis, µT")


class AirspeedNoise(_Noise):
    """``[airspeed]``: the airspeed sensor's noise (1σ).

    Attributes
    ----------
    sigma_mps : float, optional
        Airspeed noise, m/s (> 0).
    """

    sigma_mps: float | None = Field(None, gt=0.0, description="``[airspeed]``: noise 1σ, m/s")


#: sidecar table, key → ChainConfig field
NOISE_KEYS = {("gnss", "sigma_h_m"): "gnss_sigma_h_m", ("gnss", "sigma_v_m"): "gnss_sigma_v_m",
              ("gnss", "sigma_vel_mps"): "gnss_sigma_vel_mps",
              ("gnss", "vel_latency_s"): "gnss_vel_latency_s", ("baro", "sigma_m"): "baro_sigma_m",
              ("mag", "sigma_ut"): "mag_sigma_ut", ("airspeed", "sigma_mps"): "airspeed_sigma_mps"}
SIDECAR_TABLES = ("geometry", "initial", "nav", "source", "gnss", "baro", "mag", "airspeed")
"""Top-level tables a sidecar may hold (``shared/CONVENTIONS.md``); any other is refused,
like an unknown key: a misspelt ``[geometri]`` must not fall back to defaults silently."""


class Sidecar(BaseModel):
    """A log's TOML sidecar (``shared/CONVENTIONS.md``), validated; a top-level table not
    in :data:`SIDECAR_TABLES` is refused with a "did you mean" hint.

    Attributes
    ----------
    geometry : dict
        ``[geometry]``: axes and mounting as given (parsed by
        :func:`redins.geometry.axes.from_sidecar`); empty when absent.
    initial : InitialSection, optional
        ``[initial]``: the state at the first row; None when absent.
    nav : NavSection
        ``[nav]``: chain options.
    gnss, baro, mag, airspeed : GnssNoise, BaroNoise, MagNoise, AirspeedNoise
        The aids' noise figures the user gives.
    """

    model_config = ConfigDict(extra="allow")
    geometry: dict[str, Any] = Field(default_factory=dict)
    initial: InitialSection | None = None
    nav: NavSection = Field(default_factory=NavSection)
    gnss: GnssNoise = Field(default_factory=GnssNoise)
    baro: BaroNoise = Field(default_factory=BaroNoise)
    mag: MagNoise = Field(default_factory=MagNoise)
    airspeed: AirspeedNoise = Field(default_factory=AirspeedNoise)

    def noise_options(self) -> tuple[dict[str, float], dict[str, str]]:
        """(ChainConfig noise fields given in this sidecar, their sources).

        Returns
        -------
        values : dict of str to float
            ChainConfig field (:data:`NOISE_KEYS`) → the 1σ given, in the sidecar's unit.
        sources : dict of str to str
            The same fields → ``"sidecar [table] key"``.
        """
        vals, src = {}, {}
        for (table, key), fld in NOISE_KEYS.items():
            v = getattr(getattr(self, table), key)
            if v is not None:
                vals[fld] = float(v)
                src[fld] = f"sidecar [{table}] {key}"
        return vals, src

    @model_validator(mode="before")
    @classmethod
    def _known_tables(cls, data):
        if isinstance(data, dict):
            unknown = [k for k in data if k not in SIDECAR_TABLES]
            if unknown:
                hints = []
                for k in unknown:
                    close = difflib.get_close_matches(str(k), SIDECAR_TABLES, n=1)
                    hints.append(f"[{k}]" + (f" (did you mean [{close[0]}]?)" if close else ""))
                raise ValueError(f"unknown table(s) {', '.join(hints)}; known: {', '.join(SIDECAR_TABLES)}")
        return data


@dataclass
class SensorLog:
    """A generic sensor log in memory: plain arrays, SI units.

    Attributes
    ----------
    path : Path
        The log file.
    t : ndarray, shape (m,)
        Time, s, strictly increasing.
    gyro : ndarray, shape (m, Ng)
        Gyro outputs, rad/s (mean over each epoch); NaN: no sample.
    accel : ndarray, shape (m, Na)
        Accelerometer outputs, m/s² (mean specific force); NaN: no sample.
    aux : dict of str to ndarray (m,)
        The aid columns of :data:`AUX_COLUMNS` the log has, by name, CONVENTIONS units.
    h_gyro : ndarray, shape (Ng, 3)
        Gyro sensing axes, unit vectors in the instrument frame.
    h_accel : ndarray, shape (Na, 3)
        Accelerometer sensing axes, unit vectors in the instrument frame.
    mount : ndarray, shape (3, 3)
        Mounting matrix, v_body = mount · v_instrument.
    sidecar : Sidecar
        The validated sidecar (with the command-line overrides).
    extra : dict of str to ndarray (m,)
        The ``temp_gyro_*`` / ``temp_accel_*`` columns, °C, where present.
    """

    path: Path
    t: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    aux: dict[str, np.ndarray]
    h_gyro: np.ndarray
    h_accel: np.ndarray
    mount: np.ndarray
    sidecar: Sidecar
    extra: dict[str, np.ndarray] = field(default_factory=dict)


def sidecar_path(log_path: str | Path) -> Path:
    """``LOG.csv`` → ``LOG.toml``.

    Parameters
    ----------
    log_path : str or Path
        The log file.

    Returns
    -------
    Path
        The same path with the suffix ``.toml``.
    """
    p = Path(log_path)
    return p.with_suffix(".toml")


def read_table(path: str | Path) -> pd.DataFrame:
    """Read a CSV or Parquet table; errors name the file.

    Parameters
    ----------
    path : str or Path
        A ``.csv`` or ``.parquet`` file (suffix in any case).

    Returns
    -------
    pandas.DataFrame
        The table as read (no column checked).

    Raises
    ------
    redins.core.errors.LogFormatError
        The file is missing, cannot be parsed, or has another suffix.
    """
    p = Path(path)
    if not p.exists():
        raise LogFormatError(f"{p}: file not found")
    suffix = p.suffix.lower()
    try:
        if suffix == ".parquet":
            # one block per column: no consolidation copy (every column is read separately)
            return pq.read_table(p).to_pandas(split_blocks=True, self_destruct=True)
        if suffix == ".csv":
            return pd.read_csv(p)
    except Exception as exc:  # the parsers raise many types; the message names the file
        raise LogFormatError(f"{p}: cannot be read as {suffix[1:]}: {exc}") from None
    raise LogFormatError(f"{p}: unknown log format '{suffix}' (use .csv or .parquet)")


# --------------------------------------------------------------------------------------
# Outputs: written under a temporary name and renamed when complete (atomic on POSIX),
# so an interruption or an error never leaves a truncated file or replaces a good one.
# --------------------------------------------------------------------------------------
INTERRUPTED_OUTPUTS: list[Path] = []
"""Outputs abandoned by an interruption or an error (the CLI names them in its message)."""


def temporary_name(path: str | Path) -> Path:
    """The temporary name of an output while it is written: hidden, in the same directory
    (so the rename stays on one file system), same suffix (writers choose the format by it).

    Parameters
    ----------
    path : str or Path
        The output's final name.

    Returns
    -------
    Path
        ``DIR/.STEM.partPID.SUFFIX``, PID this process's id.
    """
    p = Path(path)
    return p.with_name(f".{p.stem}.part{os.getpid()}{p.suffix}")


def commit_output(tmp: Path, path: Path) -> None:
    """Rename a completed temporary file onto its final name (replacing an old one).

    Parameters
    ----------
    tmp : Path
        The completed temporary file (:func:`temporary_name`).
    path : Path
        The final name.
    """
    os.replace(tmp, path)


def abandon_output(tmp: Path, path: Path) -> None:
    """Delete the temporary file of an output that was not completed; the previous file
    at ``path``, if any, stays as it was.

    ``path`` is appended to :data:`INTERRUPTED_OUTPUTS`; a temporary file that cannot be
    deleted is left in place without an error.

    Parameters
    ----------
    tmp : Path
        The temporary file.
    path : Path
        The output's final name.
    """
    try:
        tmp.unlink()
    except (FileNotFoundError, IsADirectoryError):
        pass
    except OSError:  # e.g. a read-only directory: nothing more to do
        pass
    INTERRUPTED_OUTPUTS.append(Path(path))


class atomic_output:
    """Context manager: ``with atomic_output(path) as tmp:`` write ``tmp``; on a normal
    exit it is renamed to ``path``, on any exception (Ctrl-C included) it is deleted and
    ``path`` keeps its previous content. Creates the parent directory.

    Parameters
    ----------
    path : str or Path
        The output's final name; ``__enter__`` returns its :func:`temporary_name`.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)

    def __enter__(self) -> Path:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = temporary_name(self.path)
        return self.tmp

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            commit_output(self.tmp, self.path)
        else:
            abandon_output(self.tmp, self.path)
        return False


def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return a.samefile(b)
    except OSError:
        pass
    return a.resolve() == b.resolve()


def remove_stale_temporaries(path: str | Path) -> int:
    """Delete temporary files of ``path`` left by a process that was killed (SIGKILL, power
    loss: no chance to clean up) — ``.STEM.partPID.SUFFIX`` whose PID is not running.

    Files of this process, of a running process or of one this user may not signal are
    kept; a file that cannot be deleted is skipped.

    Parameters
    ----------
    path : str or Path
        The output's final name; its directory is searched.

    Returns
    -------
    int
        How many temporary files were removed (0 when the directory does not exist).
    """
    p = Path(path)
    if not p.parent.is_dir():
        return 0
    pat = re.compile(rf"^\.{re.escape(p.stem)}\.part(\d+){re.escape(p.suffix)}$")
    n = 0
    for q in p.parent.iterdir():
        m = pat.match(q.name)
        if not m or int(m.group(1)) == os.getpid():
            continue
        try:
            os.kill(int(m.group(1)), 0)
            continue  # its writer is still running
        except ProcessLookupError:
            pass
        except PermissionError:
            continue
        try:
            q.unlink()
            n += 1
        except OSError:
            pass
    return n


def check_output(path: str | Path, overwrite: bool, inputs=(), option: str = "--out") -> Path:
    """Refuse an output that is one of the inputs, or that exists without ``--overwrite``.

    Also refuses a directory, a parent that is not a directory and an unwritable parent;
    on success it removes stale temporaries of the output
    (:func:`remove_stale_temporaries`).

    Parameters
    ----------
    path : str or Path
        The output file.
    overwrite : bool
        The command's ``--overwrite`` flag.
    inputs : iterable of str or Path, optional
        Paths the command reads (None entries ignored).
    option : str, default "--out"
        The option naming the output, for the message.

    Returns
    -------
    Path
        ``path`` as a Path, checked.

    Raises
    ------
    redins.core.errors.ConfigError
        Naming the option, the file and the reason.
    """
    p = Path(path)
    for i in inputs:
        if i is not None and _same_file(p, Path(i)):
            raise ConfigError(f"{option} {p}: is an input of this command ({i}); choose another output")
    if p.is_dir():
        raise ConfigError(f"{option} {p}: is a directory, expected a file")
    if p.exists() and not overwrite:
        raise ConfigError(f"{option} {p}: exists; pass --overwrite to replace it")
    parent = p.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if parent.exists() and not parent.is_dir():
        raise ConfigError(f"{option} {p}: {parent} is not a directory")

    if parent.exists() and not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(f"{option} {p}: directory {parent} is not writable")
    remove_stale_temporaries(p)
    return p


def write_text_atomic(path: str | Path, text: str | bytes) -> Path:
    """Write a text (or bytes) file atomically.

    Parameters
    ----------
    path : str or Path
        The output file (its parent directory is created).
    text : str or bytes
        The content; a str is written as UTF-8.

    Returns
    -------
    Path
        The output path.
    """
    with atomic_output(path) as tmp:
        if isinstance(text, bytes):
            tmp.write_bytes(text)
        else:
            tmp.write_text(text, encoding="utf-8")
    return Path(path)


def write_table(path: str | Path, df: pd.DataFrame) -> Path:
    """Write CSV or Parquet by the file's extension (atomically).

    Parameters
    ----------
    path : str or Path
        Output file ending in ``.csv`` or ``.parquet``.
    df : pandas.DataFrame
        The table (written without its index; CSV floats with 17 significant digits).

    Returns
    -------
    Path
        The output path.

    Raises
    ------
    redins.core.errors.ConfigError
        Another suffix.
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in (".parquet", ".csv"):
        raise ConfigError(f"{p}: output must end in .csv or .parquet")
    with atomic_output(p) as tmp:
        if suffix == ".parquet":
            # no dictionary encoding: float columns never repeat and it costs 5× the write time
            df.to_parquet(tmp, index=False, compression="snappy", use_dictionary=False)
        else:
            df.to_csv(tmp, index=False, float_format="%.17g")
    return p


def write_sidecar(log_path: str | Path, data: dict[str, Any]) -> Path:
    """Write the TOML sidecar next to a log (atomically).

    Parameters
    ----------
    log_path : str or Path
        The log file; the sidecar is :func:`sidecar_path` of it.
    data : dict
        The sidecar's tables (TOML-serialisable).

    Returns
    -------
    Path
        The sidecar path.
    """
    p = sidecar_path(log_path)
    write_text_atomic(p, tomli_w.dumps(data).encode())
    return p


def _numbered(df: pd.DataFrame, prefix: str, path: Path) -> list[str]:
    pat = re.compile(rf"^{prefix}_(\d+)$")
    idx = sorted(int(m.group(1)) for c in df.columns if (m := pat.match(str(c))))
    if not idx:
        return []
    if idx != list(range(1, len(idx) + 1)):
        raise LogFormatError(
            f"{path}: columns {prefix}_k must be numbered 1..N without gaps, found {[f'{prefix}_{i}' for i in idx]}")
    return [f"{prefix}_{i}" for i in idx]


class _ArrowColumns:
    """The columns of a Parquet file read by pyarrow, with the part of the DataFrame
    interface :func:`read_log` uses (``columns``, ``len``, ``df[name]``): a Parquet log
    is navigated without importing pandas."""

    def __init__(self, table):
        self.table = table
        self.columns = list(table.column_names)

    def __len__(self) -> int:
        return int(self.table.num_rows)

    def numeric(self, name: str) -> np.ndarray | None:
        """A numeric (float, integer, boolean) column as float64, nulls as NaN; None for
        another type (converted the DataFrame way by :func:`_column`)."""

        col = self.table.column(name)
        if not (pa.types.is_floating(col.type) or pa.types.is_integer(col.type) or pa.types.is_boolean(col.type)):
            return None
        if col.type != pa.float64():  # (pyarrow.compute, ≈ 0.1 s to load: only for the other numeric types)
            col = col.cast(pa.float64(), safe=False)  # (unsafe: an int64 beyond 2⁵³ rounds, as numpy's astype)
        # from the value buffers: pyarrow's to_numpy imports pandas (≈ 0.4 s of start-up)
        out = np.empty(len(col))
        i = 0
        for ch in col.chunks:
            n = len(ch)
            out[i:i + n] = np.frombuffer(ch.buffers()[1], dtype=np.float64, count=n, offset=8 * ch.offset)
            if ch.null_count:
                bits = np.unpackbits(np.frombuffer(ch.buffers()[0], np.uint8), bitorder="little")
                out[i:i + n][bits[ch.offset:ch.offset + n] == 0] = np.nan
            i += n
        return out

    def __getitem__(self, name: str):
        return self.table.column(name).to_pandas()


def _read_parquet_columns(p: Path) -> _ArrowColumns:
    """A Parquet log's columns (errors name the file)."""

    table = prefetch.take(p)  # read in the background while the command imported its kernels
    if table is not None:
        return _ArrowColumns(table)
    try:  # ParquetFile, not pq.read_table: the latter goes through pyarrow.dataset, which imports pandas
        with pq.ParquetFile(p) as f:
            return _ArrowColumns(f.read())
    except Exception as exc:  # the parser raises many types; the message names the file
        raise LogFormatError(f"{p}: cannot be read as parquet: {exc}") from None


def _column(df: pd.DataFrame | _ArrowColumns, name: str, path: Path) -> np.ndarray:
    arr = df.numeric(name) if isinstance(df, _ArrowColumns) else None
    if arr is not None:
        return _finite_or_nan(arr, name, path)

    col = df[name]
    try:
        if col.dtype.kind in "fiub":
            arr = col.to_numpy(dtype=float)
        else:
            arr = pd.to_numeric(col, errors="raise").to_numpy(dtype=float)
    except (ValueError, TypeError):
        raise LogFormatError(f"{path}: column '{name}' holds non-numeric values") from None
    return _finite_or_nan(arr, name, path)


def _finite_or_nan(arr: np.ndarray, name: str, path: Path) -> np.ndarray:
    """``arr`` unless it holds an infinite value (NaN marks a missing sample; ±inf is an error)."""
    if not np.isfinite(arr).all() and np.isinf(arr).any():
        k = int(np.flatnonzero(np.isinf(arr))[0])
        raise LogFormatError(f"{path}: column '{name}' row {k}: infinite value")
    return arr


def _stack(df: pd.DataFrame, names: list[str], path: Path) -> np.ndarray:
    """(m, N) array of columns, column-major so that each column copies contiguously."""
    out = np.empty((len(names), len(df)))
    for i, c in enumerate(names):
        out[i] = _column(df, c, path)
    return out.T


def load_sidecar(path: str | Path | None) -> Sidecar:
    """Validate a sidecar TOML (or return an empty one when ``path`` is None/absent).

    Parameters
    ----------
    path : str, Path or None
        The sidecar file.

    Returns
    -------
    Sidecar
        The validated sidecar; the defaults when there is no file.

    Raises
    ------
    redins.core.errors.ConfigError
        The file does not validate (message: file, key, reason).
    """
    if path is None or not Path(path).exists():
        return Sidecar()
    return validate(Sidecar, load_toml(path), path)


def read_log(path: str | Path, sidecar: str | Path | None = None,
             overrides: dict[str, Any] | None = None) -> SensorLog:
    """Read and validate a generic sensor log and its geometry.

    Without a ``[geometry]``, a log with 3 gyros and 3 accelerometers is taken as an
    orthogonal IMU (identity mounting); any other count needs its axes.

    Parameters
    ----------
    path : str or Path
        The log, ``.csv`` or ``.parquet`` (columns in ``shared/CONVENTIONS.md``).
    sidecar : str or Path, optional
        The sidecar; None: :func:`sidecar_path` of the log, used where it exists.
    overrides : dict, optional
        Sidecar keys given on the command line, e.g.
        ``{"geometry": {"gyro": "pyramid", "alpha_deg": 30}, "initial": {"lat": 48}}``;
        they replace the sidecar's values key by key (None values ignored).

    Returns
    -------
    SensorLog
        The log's arrays in SI units, its axes and the validated sidecar.

    Raises
    ------
    redins.core.errors.LogFormatError
        Missing or unreadable file; no ``t``; fewer than 2 rows; NaN or not strictly
        increasing ``t``; fewer than 3 gyro or accelerometer columns, or gaps in their
        numbering; non-numeric or infinite values.
    redins.core.errors.ConfigError
        A sidecar named but missing or not valid; a missing geometry for N ≠ 3; axis
        counts that do not match the columns.
    """
    p = Path(path)
    if not p.exists():
        raise LogFormatError(f"{p}: file not found")
    sc_path = Path(sidecar) if sidecar else sidecar_path(p)
    if sidecar and not sc_path.exists():  # asked for by name: its absence is an error
        raise ConfigError(f"{sc_path}: file not found (--sidecar)")
    raw = load_toml(sc_path) if sc_path.exists() else {}
    for section, values in (overrides or {}).items():
        values = {k: v for k, v in values.items() if v is not None}
        if values:
            raw.setdefault(section, {}).update(values)
    sc = validate(Sidecar, raw, sc_path)

    # Parquet straight from pyarrow (no pandas import on the `redins nav` path); CSV by pandas
    df = _read_parquet_columns(p) if p.suffix.lower() == ".parquet" else read_table(p)
    if "t" not in df.columns:
        raise LogFormatError(f"{p}: required column 't' (s) is missing")
    if len(df) < 2:
        raise LogFormatError(f"{p}: needs at least 2 rows (the first is the initial epoch), has {len(df)}")
    t = _column(df, "t", p)
    if np.isnan(t).any():
        raise LogFormatError(f"{p}: column 't' row {int(np.flatnonzero(np.isnan(t))[0])}: NaN time")
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        raise LogFormatError(f"{p}: column 't' must be strictly increasing; row {int(bad[0]) + 1} "
                             f"has t={t[bad[0] + 1]!r} after {t[bad[0]]!r}")
    gcols = _numbered(df, "gyro", p)
    acols = _numbered(df, "accel", p)
    if len(gcols) < 3:
        raise LogFormatError(f"{p}: needs at least 3 gyro columns gyro_1..gyro_N, found {len(gcols)}")
    if len(acols) < 3:
        raise LogFormatError(f"{p}: needs at least 3 accelerometer columns accel_1..accel_N, found {len(acols)}")
    gyro = _stack(df, gcols, p)
    accel = _stack(df, acols, p)
    aux = {c: _column(df, c, p) for c in AUX_COLUMNS if c in df.columns}
    extra = {c: _column(df, c, p) for c in df.columns
             if str(c).startswith(("temp_gyro_", "temp_accel_"))}

    geo = dict(sc.geometry)
    if not geo:
        # no geometry given: an orthogonal IMU when N = 3, otherwise the user must say
        if len(gcols) == 3 and len(acols) == 3:
            geo = {"gyro": "orthogonal", "accel": "orthogonal", "mounting": "identity"}
        else:
            raise ConfigError(f"{sc_path}: key 'geometry': missing; a log with {len(gcols)} gyros and "
                              f"{len(acols)} accelerometers needs its axes (sidecar or --geometry)")
    h_g, h_a, mount = geometry.from_sidecar(geo, str(sc_path))
    if h_g.shape[0] != len(gcols):
        raise ConfigError(f"{sc_path}: key 'geometry.gyro': {h_g.shape[0]} axes but the log has "
                          f"{len(gcols)} gyro columns")
    if h_a.shape[0] != len(acols):
        raise ConfigError(f"{sc_path}: key 'geometry.accel': {h_a.shape[0]} axes but the log has "
                          f"{len(acols)} accelerometer columns")
    return SensorLog(p, t, gyro, accel, aux, h_g, h_a, mount, sc, extra)


NAV_COLUMNS = ("t", "lat", "lon", "alt", "vn", "ve", "vd", "roll", "pitch", "heading",
               "qw", "qx", "qy", "qz")


def nav_columns(t, nav, extra: dict[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
    """Navigation output columns from (m,) times and (m,10) [lat, lon, alt, v, q] (rad, m, m/s).

    Degrees at this edge only; heading in [0, 360), longitude wrapped to [−180, 180).
    Columns of ``nav`` are used as they are (the strapdown writes them column-major, so
    they are contiguous).

    Parameters
    ----------
    t : array_like, shape (m,)
        Epoch times, s.
    nav : ndarray, shape (m, 10)
        lat, lon (rad), alt (m, ellipsoidal), vn, ve, vd (m/s NED), q_b→n (scalar
        first).
    extra : dict of str to ndarray (m,), optional
        Further columns appended as they are (they replace a column of the same name).

    Returns
    -------
    dict of str to ndarray (m,)
        :data:`NAV_COLUMNS` (lat, lon, roll, pitch, heading in deg), then ``extra``.
    """
    eul = quat_to_euler_array(np.ascontiguousarray(nav[:, 6:10]))
    cols = {
        "t": np.asarray(t, dtype=float),
        "lat": np.degrees(nav[:, 0]),
        "lon": np.mod(np.degrees(nav[:, 1]) + 180.0, 360.0) - 180.0,  # the integration does not wrap
        "alt": nav[:, 2],
        "vn": nav[:, 3], "ve": nav[:, 4], "vd": nav[:, 5],
        "roll": np.degrees(eul[:, 0]),
        "pitch": np.degrees(eul[:, 1]),
        "heading": np.mod(np.degrees(eul[:, 2]), 360.0),
        "qw": nav[:, 6], "qx": nav[:, 7], "qy": nav[:, 8], "qz": nav[:, 9],
    }
    if extra:
        cols.update(extra)
    return cols


def nav_frame(t, nav, extra: dict[str, np.ndarray] | None = None) -> pd.DataFrame:
    """The navigation output columns as a DataFrame.

    Parameters
    ----------
    t, nav, extra
        As :func:`nav_columns`.

    Returns
    -------
    pandas.DataFrame
        The columns of :func:`nav_columns`.
    """

    return pd.DataFrame(nav_columns(t, nav, extra))


def concat_columns(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Concatenate blocks of columns (same keys) into one set of columns.

    Parameters
    ----------
    parts : list of dict of str to ndarray
        Blocks in time order, each with the keys of the first.

    Returns
    -------
    dict of str to ndarray
        The first block itself when there is one; else each key's arrays concatenated.
    """
    if len(parts) == 1:
        return parts[0]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def arrow_table(cols: dict[str, np.ndarray]):
    """A pyarrow Table of equal-length 1-D columns. Numeric columns are wrapped from their
    buffers (NaN stays a value, as ``pa.table`` keeps it): ``pa.array`` of a NumPy array
    imports pandas (≈ 0.4 s of a command's start-up); other dtypes go through it.

    Parameters
    ----------
    cols : dict of str to ndarray
        Column name → 1-D array, all of one length.

    Returns
    -------
    pyarrow.Table
        One column per key, in the dict's order (names as str).
    """

    kinds = {np.dtype(np.float64): pa.float64(), np.dtype(np.float32): pa.float32(),
             np.dtype(np.int64): pa.int64(), np.dtype(np.int32): pa.int32(), np.dtype(np.int16): pa.int16(),
             np.dtype(np.int8): pa.int8(), np.dtype(np.uint64): pa.uint64(), np.dtype(np.uint32): pa.uint32(),
             np.dtype(np.uint16): pa.uint16(), np.dtype(np.uint8): pa.uint8()}
    arrays = []
    for v in cols.values():
        a = np.ascontiguousarray(v)
        kind = kinds.get(a.dtype) if a.ndim == 1 else None
        arrays.append(pa.array(a) if kind is None else pa.Array.from_buffers(kind, a.size, [None, pa.py_buffer(a)]))
    return pa.Table.from_arrays(arrays, names=[str(k) for k in cols])


class TableWriter:
    """Streams blocks of columns to a CSV or Parquet file, block by block.

    Parquet blocks become row groups and are encoded/written on a background thread
    (pyarrow releases the GIL), so writing overlaps with the next block's computation
    and a long run never holds the whole table in memory. Use as a context manager.
    The table is written under a temporary name and renamed by :meth:`close`.

    Parameters
    ----------
    path : str or Path
        Output file ending in ``.csv`` or ``.parquet`` (its directory is created).

    Raises
    ------
    redins.core.errors.ConfigError
        Another suffix.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        suffix = self.path.suffix.lower()
        if suffix not in (".csv", ".parquet"):
            raise ConfigError(f"{self.path}: output must end in .csv or .parquet")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # written under a temporary name, renamed by close(): never a truncated table
        self.tmp = temporary_name(self.path)
        self.parquet = suffix == ".parquet"
        self._writer = None
        self._pool = ThreadPoolExecutor(max_workers=1)
        self._pending = None
        self._first = True
        self._done = False

    def _write(self, cols):
        if self.parquet:
            table = arrow_table(cols)
            if self._writer is None:
                self._writer = pq.ParquetWriter(self.tmp, table.schema, compression="snappy",
                                                use_dictionary=False)
            self._writer.write_table(table)
        else:
            pd.DataFrame(cols).to_csv(self.tmp, mode="w" if self._first else "a", header=self._first,
                                      index=False, float_format="%.17g")
        self._first = False

    def write(self, cols: dict[str, np.ndarray]) -> None:
        """Queue one block for writing (after the previous block has been written).

        Parameters
        ----------
        cols : dict of str to ndarray
            Column name → 1-D array, all of one length; the same columns in every block.
        """
        if self._pending is not None:
            self._pending.result()
        self._pending = self._pool.submit(self._write, cols)

    def _finish_writes(self) -> None:
        if self._pending is not None:
            pending, self._pending = self._pending, None
            pending.result()
        if self._writer is not None:
            w, self._writer = self._writer, None
            w.close()

    def close(self) -> None:
        """Finish the writes and rename the completed table onto its name."""
        try:
            self._finish_writes()
        except BaseException:
            self.abort()
            raise
        self._pool.shutdown()
        if self._first:  # nothing written: no file (as before), nothing renamed
            self._done = True
        if not self._done:
            self._done = True
            commit_output(self.tmp, self.path)

    def abort(self) -> None:
        """Abandon the table: the temporary file is deleted, a previous file kept."""
        try:
            self._finish_writes()
        except BaseException:
            pass
        self._pool.shutdown(wait=True, cancel_futures=True)
        if not self._done:
            self._done = True
            abandon_output(self.tmp, self.path)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False


def write_columns(path: str | Path, cols: dict[str, np.ndarray]) -> Path:
    """Write columns of equal length as CSV or Parquet (Parquet without a pandas detour).

    Parameters
    ----------
    path : str or Path
        Output file: ``.parquet`` is written by pyarrow, any other suffix goes to
        :func:`write_table` (``.csv``, or the error below).
    cols : dict of str to ndarray
        Column name → 1-D array, all of one length.

    Returns
    -------
    Path
        ``path`` as a Path.

    Raises
    ------
    redins.core.errors.ConfigError
        A suffix other than ``.csv`` or ``.parquet`` (from :func:`write_table`).
    """
    p = Path(path)
    if p.suffix.lower() == ".parquet":
        with atomic_output(p) as tmp:
            pq.write_table(arrow_table(cols), tmp, compression="snappy", use_dictionary=False)
        return p

    return write_table(p, pd.DataFrame(cols))


def initial_from_sidecar(sc: Sidecar, source: str | Path) -> InitialSection:
    """The ``[initial]`` table of a sidecar, which must be there.

    Parameters
    ----------
    sc : Sidecar
        The validated sidecar.
    source : str or Path
        The sidecar file, for the message.

    Returns
    -------
    InitialSection
        ``sc.initial``.

    Raises
    ------
    redins.core.errors.ConfigError
        The sidecar has no ``[initial]``.
    """
    if sc.initial is None:
        raise ConfigError(f"{source}: key 'initial': missing (lat, lon, alt, attitude of the first row); "
                          "give a sidecar [initial] table or --lat/--lon options")
    return sc.initial
