"""The serve TOML: ``[server]``, ``[[outputs]]`` and the sensor block ([geometry],
[initial], [nav] as in a log sidecar), validated (``docs/server.md``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from redins.core.config import load_toml, validate
from redins.core.errors import ConfigError
from redins.io import bus
from redins.outputs.encoders import check_kind

__all__ = ["DEFAULT_LISTEN_PORT", "DestinationConfig", "ServerSection", "ServeConfig", "parse_endpoint",
           "load_serve_config"]

DEFAULT_LISTEN_PORT = 14660
"""Default UDP port of the sensor-bus input (address 127.0.0.1 unless told otherwise)."""


def parse_endpoint(text: str, default_host: str = "127.0.0.1", what: str = "address") -> tuple[str, int]:
    """``udp:HOST:PORT``, ``HOST:PORT``, ``:PORT`` or ``PORT`` → (host, port).

    Only UDP is supported. IPv6 hosts in brackets (``udp:[::1]:9000``)."""
    s = str(text).strip()
    if s.lower().startswith("udp:"):
        s = s[4:]
    elif ":" in s and s.split(":", 1)[0].lower() in ("tcp", "serial", "tcpin", "udpin", "udpout"):
        raise ConfigError(f"{what} '{text}': only udp:HOST:PORT is supported")
    host, port_s = default_host, s
    if s.startswith("["):
        end = s.find("]")
        if end < 0 or not s[end + 1:].startswith(":"):
            raise ConfigError(f"{what} '{text}': expected udp:[HOST]:PORT")
        host, port_s = s[1:end], s[end + 2:]
    elif ":" in s:
        host, port_s = s.rsplit(":", 1)
        host = host or default_host
    try:
        port = int(port_s)
    except ValueError:
        raise ConfigError(f"{what} '{text}': port '{port_s}' is not a number") from None
    if not 0 <= port <= 65535:
        raise ConfigError(f"{what} '{text}': port {port} outside 0..65535")
    return host, port


class DestinationConfig(BaseModel):
    """One output destination (``[[outputs]]`` table of the serve TOML)."""

    model_config = ConfigDict(extra="forbid")
    kind: str = Field(..., description="output protocol: a registered encoder (redins.outputs.encoders), "
                      "nav | mavlink | nmea built in")
    to: str = Field(..., description="udp:HOST:PORT")
    rate_hz: float | None = Field(None, ge=0.0, description="binary packet rate, Hz (nav; None = every epoch)")
    rates: dict[str, float] = Field(default_factory=dict, description="per-message rates, Hz (mavlink, nmea)")
    system_id: int = Field(1, ge=1, le=255)
    component_id: int | None = Field(None, ge=0, le=255, description="MAVLink component (default 197)")
    odometry_frame: Literal["LOCAL_NED", "LOCAL_FRD"] = "LOCAL_NED"
    per_frame: bool = Field(False, description="MAVLink: one datagram per frame instead of per epoch")
    talker: str = "GN"
    heading_talker: str = "IN"
    nsats: int | None = None
    hdop: float | None = None

    @field_validator("kind")
    @classmethod
    def _kind(cls, v):
        try:
            return check_kind(v)
        except ConfigError as exc:  # pydantic reports a ValueError with the key
            raise ValueError(str(exc)) from None

    @field_validator("to")
    @classmethod
    def _to(cls, v):
        parse_endpoint(v, what="destination")
        return v


class ServerSection(BaseModel):
    """``[server]`` table of the serve TOML."""

    model_config = ConfigDict(extra="forbid")
    listen: str = Field(f"127.0.0.1:{DEFAULT_LISTEN_PORT}", description="sensor-bus input, udp:HOST:PORT")
    max_datagram: int = Field(1472, ge=22, le=65507, description="larger datagrams are refused, bytes")
    rcvbuf: int = Field(4 << 20, ge=0, description="SO_RCVBUF requested, bytes (0 = system default)")
    hold_ms: float = Field(20.0, gt=0.0, description="longest wait of a decoded IMU packet for the chain, ms")
    coalesce: bool = Field(True, description="sleep until shortly before the next epoch is due instead "
                           "of waking up for every datagram (saves CPU at 1 kHz)")
    coalesce_guard_ms: float = Field(3.0, ge=0.0, description="wake up this long before the next epoch-"
                                     "closing datagram is expected (on the sender's schedule), ms")
    batch_packets: int = Field(0, ge=0, description="step the chain at the latest after this many IMU "
                               "packets (0 = the samples of one epoch, n)")
    step_with_outputs: bool = Field(True, description="step the chain at the epochs an output is due: an "
                                    "epoch for which no destination sends anything waits for the next one "
                                    "(at most max_defer_epochs); the solution is the same, fewer chain calls")
    max_defer_epochs: int = Field(9, ge=0, description="most epochs that wait for the next step (0 = step "
                                  "at every epoch)")
    log_interval_s: float = Field(1.0, gt=0.0, description="health log line period, s")
    aux_max_age_s: float = Field(1.0, ge=0.0, description="a slow-sensor sample arriving after its epoch "
                                 "was processed is put on the next epoch if at most this old, else dropped")
    aided_timeout_s: float = Field(2.0, gt=0.0, description="*_AIDED status bits: an update of the aid "
                                   "accepted by the filter within this time, s")
    display_hold_s: float = Field(0.2, ge=0.0, description="barometer reading held for the outputs, s")
    simulated: bool = Field(False, description="set the SIMULATED status bit (emulated sensor unit)")
    max_unit_time_s: float = Field(3.2e8, gt=0.0, description="packets whose unit clock t_us exceeds this "
                                   "(about 10 years) are dropped as implausible, s")
    confirm_packets: int = Field(bus.CONFIRM_PACKETS, ge=1, le=100_000, description="IMU frames of a new "
                                 "stream (a restart, or a jump beyond gap_max / dt_max_s) needed in sequence "
                                 "to confirm it; one frame never changes the stream")
    confirm_packets_slow: int = Field(bus.CONFIRM_PACKETS_SLOW, ge=1, le=10_000, description="frames of a "
                                      "new slow-sensor stream needed to confirm it")
    confirm_s: float = Field(bus.CONFIRM_S, ge=0.0, le=60.0, description="unit-clock span a new stream must "
                             "cover, and wall-clock silence of the current one, before it is confirmed, s")
    gap_max: int = Field(bus.GAP_MAX, ge=0, le=2**31 - 1, description="largest forward sequence jump "
                         "accepted from one frame (counted as lost packets), packets")
    dt_max_s: float = Field(bus.DT_MAX_S, gt=0.0, description="largest forward unit-clock step accepted "
                            "from one frame, s")
    auth_key: str | None = Field(None, description="authenticated frames only (docs/wire-formats.md): the "
                                 "shared key, 32 to 128 hex digits (16 to 64 bytes); None = off")

    @field_validator("auth_key")
    @classmethod
    def _key(cls, v):
        if v is None:
            return v
        try:
            key = bytes.fromhex(v)
        except ValueError:
            raise ValueError("auth_key: expected hex digits") from None
        if not 16 <= len(key) <= 64:
            raise ValueError(f"auth_key: {len(key)} bytes, 16 to 64 expected")
        return v
    utc: Literal["host"] | float = Field("host", description="UTC of the NMEA sentences: 'host' = the "
                                         "host clock at the first epoch, or POSIX seconds of t = 0")
    gc_freeze: bool = Field(True, description="freeze the objects that exist when serving starts "
                            "(gc.freeze): full garbage collections then skip them instead of "
                            "stalling the loop for ~100 ms every few seconds")
    nice: int | None = Field(None, ge=-20, le=19, description="nice value the service sets for itself "
                             "when it starts serving (lower = higher CPU priority against other work on "
                             "the host; below the current value needs CAP_SYS_NICE: refused → logged, "
                             "not fatal); None = unchanged")
    realtime_priority: int | None = Field(None, ge=1, le=99, description="run the service under the "
                                          "SCHED_FIFO real-time policy at this priority (1-99) when it "
                                          "starts serving: it then preempts every normal process of the "
                                          "host when a datagram arrives (needs CAP_SYS_NICE or an "
                                          "RLIMIT_RTPRIO allowance: refused → logged, not fatal; Linux "
                                          "only); None = the normal policy")
    cpu_latency_us: int | None = Field(None, ge=0, le=2_000_000_000, description="CPU wake-up latency "
                                       "the service requests while it serves (Linux PM QoS, "
                                       "/dev/cpu_dma_latency): idle CPUs then stay out of sleep states "
                                       "slower to leave than this, µs. 0 = idle CPUs poll instead of "
                                       "halting: the lowest latency, but an idle CPU is kept running "
                                       "(power; on a virtual machine the host's core is not given away). "
                                       "Needs write access to /dev/cpu_dma_latency (root): refused → "
                                       "logged, not fatal; released when the service stops. None = no "
                                       "request")


class ServeConfig(BaseModel):
    """The whole serve TOML: [server], [[outputs]], and the sensor block like a log
    sidecar: [geometry], [initial], [nav] (``shared/CONVENTIONS.md``)."""

    model_config = ConfigDict(extra="allow")
    server: ServerSection = Field(default_factory=ServerSection)
    outputs: list[DestinationConfig] = Field(default_factory=list)
    geometry: dict[str, Any] = Field(default_factory=dict)
    initial: dict[str, Any] | None = None
    nav: dict[str, Any] = Field(default_factory=dict)


def load_serve_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> ServeConfig:
    """Read and validate a serve TOML (or none: defaults), then apply ``overrides``
    (``{"server": {...}, "outputs": [...extra destinations], "geometry": {...},
    "initial": {...}, "nav": {...}}``; tables are merged key by key, outputs appended)."""
    raw: dict[str, Any] = load_toml(path) if path is not None else {}
    src = str(path) if path is not None else "<command line>"
    for section, values in (overrides or {}).items():
        if section == "outputs":
            raw["outputs"] = list(raw.get("outputs", [])) + list(values)
            continue
        values = {k: v for k, v in (values or {}).items() if v is not None}
        if values:
            raw.setdefault(section, {}).update(values)
    cfg = validate(ServeConfig, raw, src)
    cfg.__dict__["source"] = src
    return cfg

