"""NMEA 0183 output of the navigation computer.

Sentences (field mapping and choices in ``docs/outputs.md``):

* ``--GGA`` fix data, ``--RMC`` recommended minimum, ``--VTG`` course and speed over
  ground, ``--GST`` position error statistics (1σ north, east, down) — talker ``GN``
  by default;
* ``--HDT`` true heading and ``--THS`` true heading with mode — talker ``IN``
  (integrated navigation) by default;
* ``PASHR`` attitude (heading, roll, pitch and their 1σ; the de-facto standard attitude
  sentence of INS/GNSS units, field layout of Trimble/NovAtel);
* ``PRDNS,ATT`` and ``PRDNS,STA``, this project's proprietary sentences (manufacturer
  mnemonic ``RDN``, not NMEA-registered): attitude with 1σ and validity in 0.001°, and
  status bits, FDI bits and velocity 1σ.

Formats: UTC hhmmss.ss; latitude ddmm.mmmmm, longitude dddmm.mmmmm (1e-5 minute ≈ 2 cm);
altitude 0.01 m; speed in knots and km/h to 0.001; angles in degrees, true. Every
sentence is ≤ 82 characters including ``$`` and CR LF; empty fields mean "not available".
Checksum: XOR of the characters between ``$`` and ``*``, two upper-case hex digits.
"""

from __future__ import annotations

import datetime as _dt
import math
from collections.abc import Mapping

from redins.outputs import NavEpoch, RateScheduler, StatusBits as _B, geoid_height
from redins.outputs.encoders import OutputEncoder

__all__ = [
    "KNOT",
    "DEFAULT_EPOCH_UNIX",
    "DEFAULT_RATES",
    "SENTENCES",
    "nmea_checksum",
    "nmea_sentence",
    "format_lat",
    "format_lon",
    "NmeaOutput",
    "NmeaEncoder",
]

KNOT = 1852.0 / 3600.0
"""1 knot in m/s (exact)."""
DEFAULT_EPOCH_UNIX = 946684800.0
"""UTC of t = 0 when an epoch has no ``time_unix``: 2000-01-01T00:00:00Z."""

DEFAULT_RATES: dict[str, float] = {
    "GGA": 10.0,
    "RMC": 10.0,
    "VTG": 10.0,
    "HDT": 10.0,
    "THS": 10.0,
    "PASHR": 10.0,
    "PRDNS": 10.0,
    "GST": 1.0,
}
"""Default rates in Hz. ``PRDNS`` stands for both PRDNS sentences (ATT then STA)."""
SENTENCES = tuple(DEFAULT_RATES)

_MINUTE_UNITS = 100000  # 1e-5 minute resolution of latitude/longitude


def nmea_checksum(body: str) -> str:
    """XOR of the characters of ``body`` (the text between ``$`` and ``*``), as 2 hex digits.

    Parameters
    ----------
    body : str
        The sentence text between ``$`` and ``*`` (ASCII).

    Returns
    -------
    str
        Two upper-case hex digits.

    Raises
    ------
    UnicodeEncodeError
        ``body`` is not ASCII.
    """
    c = 0
    for ch in body.encode("ascii"):
        c ^= ch
    return f"{c:02X}"


def nmea_sentence(body: str) -> str:
    """``$`` + body + ``*`` + checksum + CR LF.

    Parameters
    ----------
    body : str
        The sentence text between ``$`` and ``*`` (ASCII), e.g. ``"GNGGA,…"``.

    Returns
    -------
    str
        The complete sentence.
    """
    return f"${body}*{nmea_checksum(body)}\r\n"


def _latlon(deg: float, width: int, pos: str, neg: str) -> tuple[str, str]:
    if not math.isfinite(deg):
        return "", ""
    units = round(abs(deg) * 60.0 * _MINUTE_UNITS)
    d, rem = divmod(units, 60 * _MINUTE_UNITS)
    mm, frac = divmod(rem, _MINUTE_UNITS)
    return f"{d:0{width}d}{mm:02d}.{frac:05d}", (pos if deg >= 0 else neg)


def format_lat(lat: float) -> tuple[str, str]:
    """Latitude (rad) → (``ddmm.mmmmm``, ``N``/``S``); ("", "") if not finite.

    Parameters
    ----------
    lat : float
        Geodetic latitude, rad.

    Returns
    -------
    (value, hemisphere) : tuple of str
        Degrees and minutes rounded to 1e-5 minute, and ``"N"`` (lat ≥ 0) or ``"S"``.
    """
    return _latlon(math.degrees(lat), 2, "N", "S")


def format_lon(lon: float) -> tuple[str, str]:
    """Longitude (rad, any range, wrapped to [−180°, 180°)) → (``dddmm.mmmmm``, ``E``/``W``).

    Parameters
    ----------
    lon : float
        Longitude, rad, any range.

    Returns
    -------
    (value, hemisphere) : tuple of str
        Degrees and minutes rounded to 1e-5 minute, and ``"E"`` (≥ 0 after wrapping) or
        ``"W"``; ("", "") if not finite.
    """
    if not math.isfinite(lon):
        return "", ""
    d = (math.degrees(lon) + 180.0) % 360.0 - 180.0
    return _latlon(d, 3, "E", "W")


def _deg360(rad: float, decimals: int) -> str:
    """Angle in [0, 360) with ``decimals`` decimals (rounding never gives 360)."""
    if not math.isfinite(rad):
        return ""
    v = round(math.degrees(rad) % 360.0, decimals)
    if v >= 360.0:
        v = 0.0
    return f"{v:.{decimals}f}"


def _signed(rad: float, decimals: int, limit: float = 999.0) -> str:
    if not math.isfinite(rad):
        return ""
    v = max(-limit, min(limit, math.degrees(rad)))
    return f"{v:+.{decimals}f}"


def _num(v: float, fmt: str, limit: float = 99999.0) -> str:
    if not math.isfinite(v):
        return ""
    return format(max(-limit, min(limit, v)), fmt)


def _sigma_deg(rad: float) -> str:
    return _num(math.degrees(rad), ".3f", 999.999) if math.isfinite(rad) else ""


class NmeaOutput:
    """NMEA 0183 sentences from navigation epochs.

    Parameters
    ----------
    talker : str, default "GN"
        Talker ID of the position sentences GGA, RMC, VTG, GST.
    heading_talker : str, default "IN"
        Talker ID of HDT and THS (integrated navigation).
    rates : mapping of str to float, optional
        Sentence → Hz, merged over :data:`DEFAULT_RATES` (0 disables one).
    epoch_unix : float, default :data:`DEFAULT_EPOCH_UNIX`
        UTC (POSIX s) of t = 0, used when an epoch has no ``time_unix``.
    geoid_separation : float or callable, default 0
        Geoid undulation N, m, or a callable (lat, lon) rad → m: GGA altitude above MSL
        = h − N and the GGA separation field = N. 0: no geoid model (the MSL field
        carries the ellipsoidal height).
    min_course_speed : float, default 0.05
        Below this ground speed (m/s) the course fields are empty.
    nsats : int, optional
        Value of the GGA satellites field (empty if None).
    hdop : float, optional
        Value of the GGA HDOP field (empty if None).

    Raises
    ------
    ValueError
        A talker ID that is not two upper-case ASCII letters or digits, or an unknown
        sentence in ``rates``.
    """

    def __init__(
        self,
        talker: str = "GN",
        heading_talker: str = "IN",
        rates: Mapping[str, float] | None = None,
        *,
        epoch_unix: float = DEFAULT_EPOCH_UNIX,
        geoid_separation=0.0,
        min_course_speed: float = 0.05,
        nsats: int | None = None,
        hdop: float | None = None,
    ):
        for name, tk in (("talker", talker), ("heading_talker", heading_talker)):
            if not (len(tk) == 2 and tk.isascii() and tk.isalnum() and tk.isupper()):
                raise ValueError(f"{name} {tk!r}: expected two upper-case letters, e.g. 'GN'")
        r = dict(DEFAULT_RATES)
        for name, hz in (rates or {}).items():
            if name not in DEFAULT_RATES:
                raise ValueError(f"unknown NMEA sentence {name!r}; known: {list(SENTENCES)}")
            r[name] = hz
        self.talker, self.heading_talker = talker, heading_talker
        self.rates = r
        self.scheduler = RateScheduler(r)
        self.epoch_unix = float(epoch_unix)
        self.geoid_separation = geoid_separation
        self.min_course_speed = float(min_course_speed)
        self.nsats, self.hdop = nsats, hdop

    # ---- per-epoch entry points -----------------------------------------------------
    def update(self, ep: NavEpoch) -> bytes:
        """The sentences due at this epoch (ASCII bytes, each ending CR LF); may be b"".

        Advances the rate schedule.

        Parameters
        ----------
        ep : NavEpoch
            The epoch the sentences describe; its ``t`` (s) drives the schedule.

        Returns
        -------
        bytes
            The due sentences concatenated, in :data:`SENTENCES` order.
        """
        return "".join(self.sentences(ep, self.scheduler.due(ep.t))).encode("ascii")

    def sentences(self, ep: NavEpoch, names=None) -> list[str]:
        """Sentences ``names`` (default: all of :data:`SENTENCES`) for ``ep``, regardless
        of the schedule.

        Parameters
        ----------
        ep : NavEpoch
            The navigation epoch (SI units, NED, q_b→n).
        names : iterable of str, optional
            Sentence names of :data:`SENTENCES` (``PRDNS`` gives both PRDNS sentences).

        Returns
        -------
        list of str
            The sentences, each ending CR LF.

        Raises
        ------
        ValueError
            A name not in :data:`SENTENCES`.
        """
        out = []
        for name in SENTENCES if names is None else names:
            build = getattr(self, name.lower(), None)
            if name not in SENTENCES or build is None:
                raise ValueError(f"unknown NMEA sentence {name!r}")
            s = build(ep)
            out += s if isinstance(s, list) else [s]
        return out

    # ---- time ---------------------------------------------------------------------
    def utc(self, ep: NavEpoch) -> float:
        """UTC (POSIX s) of the epoch: ``time_unix``, else ``epoch_unix + t``.

        Parameters
        ----------
        ep : NavEpoch
            Its ``time_unix`` (POSIX s, NaN: unknown) and ``t`` (s).

        Returns
        -------
        float
            UTC, POSIX s.
        """
        return ep.time_unix if math.isfinite(ep.time_unix) else self.epoch_unix + ep.t

    def _time(self, ep: NavEpoch, decimals: int = 2) -> tuple[str, str]:
        """(hhmmss.ss…, ddmmyy), rounded once so that carries reach the date."""
        scale = 10**decimals
        ticks = round(self.utc(ep) * scale)
        days, tod = divmod(ticks, 86400 * scale)
        secs, frac = divmod(tod, scale)
        hh, rem = divmod(secs, 3600)
        mi, ss = divmod(rem, 60)
        date = _dt.date(1970, 1, 1) + _dt.timedelta(days=days)
        return f"{hh:02d}{mi:02d}{ss:02d}.{frac:0{decimals}d}", date.strftime("%d%m%y")

    # ---- mode helpers -------------------------------------------------------------
    @staticmethod
    def fix_quality(ep: NavEpoch) -> int:
        """GGA quality: 0 invalid, 1 GNSS-aided solution, 6 dead reckoning (estimated).

        Parameters
        ----------
        ep : NavEpoch
            Its position validity and GNSS aiding.

        Returns
        -------
        int
            0, 1 or 6.
        """
        if not ep.position_valid:
            return 0
        return 1 if ep.gnss_aided else 6

    @staticmethod
    def pos_mode(ep: NavEpoch) -> str:
        """RMC/VTG mode indicator: A autonomous (GNSS-aided), E estimated (dead reckoning), N not valid.

        Parameters
        ----------
        ep : NavEpoch
            Read: position validity, GNSS aiding.

        Returns
        -------
        str
            ``"A"``, ``"E"`` or ``"N"``.
        """
        if not ep.position_valid:
            return "N"
        return "A" if ep.gnss_aided else "E"

    def _ground(self, ep: NavEpoch) -> tuple[float, str]:
        vn, ve = float(ep.vel_ned[0]), float(ep.vel_ned[1])
        sog = math.hypot(vn, ve)
        if not ep.aligned or not math.isfinite(sog):
            return math.nan, ""
        cog = _deg360(math.atan2(ve, vn), 2) if sog >= self.min_course_speed else ""
        return sog, cog

    # ---- sentences ----------------------------------------------------------------
    def gga(self, ep: NavEpoch) -> str:
        """``--GGA`` fix data: UTC, position (empty when not valid), :meth:`fix_quality`,
        satellites, HDOP, altitude above MSL and geoid separation (m).

        Parameters
        ----------
        ep : NavEpoch
            Its time, lat/lon (rad), alt (m, ellipsoidal) and validity.

        Returns
        -------
        str
            The ``GGA`` sentence with the position talker, ending CR LF.
        """
        tm, _ = self._time(ep)
        ok = ep.position_valid
        lat, ns = format_lat(ep.lat) if ok else ("", "")
        lon, ew = format_lon(ep.lon) if ok else ("", "")
        n = geoid_height(self.geoid_separation, ep.lat, ep.lon) if ok else math.nan
        alt = _num(ep.alt - n, ".2f", 99999.99) if ok else ""
        sep = _num(n, ".2f", 999.99) if ok else ""
        nsats = f"{int(self.nsats):02d}" if self.nsats is not None else ""
        hdop = f"{float(self.hdop):.1f}" if self.hdop is not None else ""
        return nmea_sentence(f"{self.talker}GGA,{tm},{lat},{ns},{lon},{ew},{self.fix_quality(ep)},"
                             f"{nsats},{hdop},{alt},M,{sep},M,,")

    def rmc(self, ep: NavEpoch) -> str:
        """``--RMC`` recommended minimum: UTC, status A/V, position, speed over ground
        (knots), course over ground (deg true; empty below ``min_course_speed``), date,
        :meth:`pos_mode`.

        Parameters
        ----------
        ep : NavEpoch
            Its time, position (rad), NED velocity (m/s), alignment and
            validity.

        Returns
        -------
        str
            The ``RMC`` sentence with the position talker, ending CR LF.
        """
        tm, date = self._time(ep)
        ok = ep.position_valid
        lat, ns = format_lat(ep.lat) if ok else ("", "")
        lon, ew = format_lon(ep.lon) if ok else ("", "")
        sog, cog = self._ground(ep)
        kn = _num(sog / KNOT, ".3f", 9999.999)
        return nmea_sentence(f"{self.talker}RMC,{tm},{'A' if ok else 'V'},{lat},{ns},{lon},{ew},"
                             f"{kn},{cog},{date},,,{self.pos_mode(ep)}")

    def vtg(self, ep: NavEpoch) -> str:
        """``--VTG`` course (deg true) and speed over ground (knots and km/h),
        :meth:`pos_mode`; empty speed and course before alignment.

        Parameters
        ----------
        ep : NavEpoch
            Its NED velocity (m/s), alignment and position validity.

        Returns
        -------
        str
            The ``VTG`` sentence with the position talker, ending CR LF.
        """
        sog, cog = self._ground(ep)
        kn = _num(sog / KNOT, ".3f", 9999.999)
        kmh = _num(sog * 3.6, ".3f", 9999.999)
        return nmea_sentence(f"{self.talker}VTG,{cog},T,,M,{kn},N,{kmh},K,{self.pos_mode(ep)}")

    def gst(self, ep: NavEpoch) -> str:
        """``--GST`` position error statistics: UTC, the error ellipse's semi-major and
        semi-minor axes (the larger and smaller of σN, σE, m) and orientation (0° or
        90°), σN, σE, σD (m); the RMS field empty.

        Parameters
        ----------
        ep : NavEpoch
            Its time and ``sigma_pos`` (1σ north, east, down, m).

        Returns
        -------
        str
            The ``GST`` sentence with the position talker, ending CR LF.
        """
        tm, _ = self._time(ep)
        sn, se, sd = (float(v) for v in ep.sigma_pos)
        if math.isfinite(sn) and math.isfinite(se):
            major, minor, orient = (sn, se, "0.0") if sn >= se else (se, sn, "90.0")
            f = [_num(major, ".3f", 9999.999), _num(minor, ".3f", 9999.999), orient]
        else:
            f = ["", "", ""]
        return nmea_sentence(f"{self.talker}GST,{tm},,{','.join(f)},{_num(sn, '.3f', 9999.999)},"
                             f"{_num(se, '.3f', 9999.999)},{_num(sd, '.3f', 9999.999)}")

    def hdt(self, ep: NavEpoch) -> str:
        """``--HDT`` true heading (deg, 0.01°); empty before alignment.

        Parameters
        ----------
        ep : NavEpoch
            Its heading (``euler[2]``, rad) and alignment.

        Returns
        -------
        str
            The ``HDT`` sentence with the heading talker, ending CR LF.
        """
        h = _deg360(ep.euler[2], 2) if ep.aligned else ""
        return nmea_sentence(f"{self.heading_talker}HDT,{h},T")

    def ths(self, ep: NavEpoch) -> str:
        """``--THS`` true heading with mode: A autonomous, S simulator (SIMULATED status),
        V not valid.

        Parameters
        ----------
        ep : NavEpoch
            Its heading (rad), alignment and SIMULATED status bit.

        Returns
        -------
        str
            The ``THS`` sentence with the heading talker, ending CR LF.
        """
        h = _deg360(ep.euler[2], 2) if ep.aligned else ""
        mode = "V" if not (ep.aligned and h) else ("S" if ep.status & _B.SIMULATED else "A")
        return nmea_sentence(f"{self.heading_talker}THS,{h},{mode}")

    def pashr(self, ep: NavEpoch) -> str:
        """PASHR (Trimble/NovAtel layout). GNSS quality: 0 not valid, 1 GNSS-aided, 6 dead
        reckoning; IMU alignment status: 1 aligning, 2 degraded, 3 aligned (unaided),
        4 full navigation (GNSS-aided). Heave (field 6) empty.

        Parameters
        ----------
        ep : NavEpoch
            Its time, Euler angles and ``sigma_att`` (rad), alignment, status bits
            and GNSS aiding.

        Returns
        -------
        str
            The sentence (UTC to 0.001 s; angles and their 1σ in deg), ending CR LF.
        """
        tm, _ = self._time(ep, 3)
        a = ep.aligned
        r, p, h = ep.euler
        sr, sp, sh = ep.sigma_att
        gq = 0 if not a else (1 if ep.gnss_aided else 6)
        if not a:
            ia = 1
        elif ep.status & (_B.DEGRADED | _B.FDI_ALARM):
            ia = 2
        else:
            ia = 4 if ep.gnss_aided else 3
        att = [_deg360(h, 2), "T", _signed(r, 2), _signed(p, 2)] if a else ["", "T", "", ""]
        sig = [_sigma_deg(sr), _sigma_deg(sp), _sigma_deg(sh)] if a else ["", "", ""]
        return nmea_sentence(f"PASHR,{tm},{','.join(att)},,{','.join(sig)},{gq},{ia}")

    def prdns(self, ep: NavEpoch) -> list[str]:
        """``PRDNS,ATT`` and ``PRDNS,STA`` (this project's proprietary sentences).

        Parameters
        ----------
        ep : NavEpoch
            The epoch both sentences describe.

        Returns
        -------
        list of str
            [:meth:`prdns_att`, :meth:`prdns_sta`].
        """
        return [self.prdns_att(ep), self.prdns_sta(ep)]

    def prdns_att(self, ep: NavEpoch) -> str:
        """$PRDNS,ATT,time,roll,pitch,heading,σroll,σpitch,σheading,valid (deg, 0.001°; A/V).

        Parameters
        ----------
        ep : NavEpoch
            Its time, Euler angles and ``sigma_att`` (rad) and alignment.

        Returns
        -------
        str
            The ``PRDNS,ATT`` sentence, ending CR LF (angle fields empty before
            alignment).
        """
        tm, _ = self._time(ep)
        r, p, h = ep.euler
        sr, sp, sh = ep.sigma_att
        a = ep.aligned
        f = [_signed(r, 3), _signed(p, 3), _deg360(h, 3)] if a else ["", "", ""]
        s = [_sigma_deg(sr), _sigma_deg(sp), _sigma_deg(sh)] if a else ["", "", ""]
        return nmea_sentence(f"PRDNS,ATT,{tm},{','.join(f)},{','.join(s)},{'A' if a else 'V'}")

    def prdns_sta(self, ep: NavEpoch) -> str:
        """$PRDNS,STA,time,status(4 hex),fdi(8 hex),σvn,σve,σvd (m/s).

        Parameters
        ----------
        ep : NavEpoch
            Its time, ``status``, ``fdi`` and ``sigma_vel`` (1σ north, east, down,
            m/s).

        Returns
        -------
        str
            The ``PRDNS,STA`` sentence, ending CR LF.
        """
        tm, _ = self._time(ep)
        sv = [_num(float(v), ".3f", 9999.999) for v in ep.sigma_vel]
        return nmea_sentence(f"PRDNS,STA,{tm},{ep.status & 0xFFFF:04X},{ep.fdi & 0xFFFFFFFF:08X},{','.join(sv)}")


class NmeaEncoder(OutputEncoder):
    """NMEA 0183 as an output protocol (kind ``nmea``): the sentences due at an epoch in
    one datagram (:meth:`NmeaOutput.update`).

    Parameters
    ----------
    out : NmeaOutput
        The sentence builder; its scheduler is the encoder's.
    """

    name = "nmea"

    def __init__(self, out: NmeaOutput):
        self.out = out
        self.scheduler = out.scheduler
        self.due_by = self.scheduler.any_due_by  # (the protocol's look ahead, one call less)

    @classmethod
    def from_config(cls, cfg) -> "NmeaEncoder":
        """The encoder of one ``kind = "nmea"`` destination.

        Parameters
        ----------
        cfg : redins.realtime.config.DestinationConfig
            Its ``[[outputs]]`` table: ``talker``, ``heading_talker``, ``rates``,
            ``nsats``, ``hdop``.

        Returns
        -------
        NmeaEncoder
            The configured encoder.

        Raises
        ------
        ValueError
            A bad talker ID or an unknown sentence name.
        """
        return cls(NmeaOutput(cfg.talker, cfg.heading_talker, rates=cfg.rates, nsats=cfg.nsats, hdop=cfg.hdop))

    def encode(self, epoch: NavEpoch) -> list[bytes]:
        """The datagram due at ``epoch``: every sentence due, in one payload.

        Parameters
        ----------
        epoch : NavEpoch
            The epoch the sentences describe (SI units, NED, q_b→n).

        Returns
        -------
        list of bytes
            One datagram, or none when nothing is due.
        """
        b = self.out.update(epoch)
        return [b] if b else []

    def set_utc(self, epoch_unix: float) -> None:
        """Set the UTC of t = 0 used for epochs without ``time_unix``.

        Parameters
        ----------
        epoch_unix : float
            UTC of t = 0, POSIX s.
        """
        self.out.epoch_unix = epoch_unix
