"""``redins serve`` (the real-time navigation computer) and ``redins emulate`` (the
sensor block on the network). Details: ``docs/server.md``."""

from __future__ import annotations

import json
import logging
import signal
import sys
from pathlib import Path
from typing import Optional

import click

from redins.cli.options import geometry_options, initial_state_options


def _rates(items: list[str] | None, what: str) -> dict[str, float]:
    from redins.core.errors import ConfigError

    out: dict[str, float] = {}
    for it in items or []:
        name, sep, hz = it.partition("=")
        try:
            if not sep:
                raise ValueError
            out[name.strip().upper()] = float(hz)
        except ValueError:
            raise ConfigError(f"{what} '{it}': expected NAME=HZ, e.g. ATTITUDE=20") from None
    return out


def _fault(spec: str) -> dict:
    """``kind:index:type:t_start[:magnitude[:t_end]]`` or a JSON object → Fault dict."""
    from redins.core.errors import ConfigError

    s = spec.strip()
    if s.startswith("{"):
        try:
            return json.loads(s)
        except json.JSONDecodeError as exc:
            raise ConfigError(f"--fault '{spec}': not valid JSON: {exc}") from None
    parts = s.split(":")
    if len(parts) < 4:
        raise ConfigError(f"--fault '{spec}': expected kind:index:type:t_start[:magnitude[:t_end]]")
    try:
        d = {"kind": parts[0], "index": int(parts[1]), "type": parts[2], "t_start": float(parts[3])}
        if len(parts) > 4 and parts[4]:
            d["magnitude"] = float(parts[4])
        if len(parts) > 5 and parts[5]:
            d["t_end"] = float(parts[5])
    except ValueError:
        raise ConfigError(f"--fault '{spec}': index, t_start, magnitude and t_end must be numbers") from None
    return d


def _read_auth_key(path: Path) -> bytes:
    """The shared key of authenticated frames: ``[server] auth_key`` of a serve TOML, or
    a file holding only its hex digits."""
    from redins.core.config import load_toml
    from redins.core.errors import ConfigError

    if not path.is_file():
        raise ConfigError(f"--auth-key-file {path}: file not found")
    if path.suffix.lower() == ".toml":
        text = load_toml(path).get("server", {}).get("auth_key")
        if not text:
            raise ConfigError(f"{path}: key 'server.auth_key': missing")
    else:
        text = path.read_text(errors="replace").strip()
    try:
        key = bytes.fromhex(str(text))
    except ValueError:
        raise ConfigError(f"{path}: the authentication key must be hex digits") from None
    if not 16 <= len(key) <= 64:
        raise ConfigError(f"{path}: authentication key of {len(key)} bytes, 16 to 64 expected")
    return key


def _setup_logging(quiet: bool) -> None:
    h = logging.StreamHandler(sys.stderr)
    h.setFormatter(logging.Formatter("%(asctime)s %(message)s", "%H:%M:%S"))
    lg = logging.getLogger("redins.serve")
    lg.handlers[:] = [h]
    lg.setLevel(logging.INFO)
    lg.propagate = False
    logging.getLogger("redins.serve.health").setLevel(logging.WARNING if quiet else logging.INFO)


@click.option('--config', '-c', 'config', type=click.Path(path_type=Path), default=None,
              help="serve TOML with the tables server, "
                   "outputs, geometry, initial, nav (docs/server.md)")
@click.option('--listen', default=None, help="sensor-bus input udp:HOST:PORT (default 127.0.0.1:14660)")
@click.option('--nav', 'nav', multiple=True, help="binary navigation packets to udp:HOST:PORT "
                                                  "(repeatable)")
@click.option('--mavlink', 'mavlink', multiple=True, help="MAVLink 2 to udp:HOST:PORT (repeatable)")
@click.option('--nmea', 'nmea', multiple=True, help="NMEA 0183 to udp:HOST:PORT (repeatable)")
@click.option('--output', 'output', multiple=True, help="KIND=udp:HOST:PORT: a destination of any "
                                                        "registered output kind at its default rates (repeatable)")
@click.option('--nav-rate', type=float, default=None, help="binary packet rate of --nav destinations, Hz "
                                                           "(default every epoch)")
@click.option('--mavlink-rate', multiple=True, help="MAVLink rate NAME=HZ for --mavlink "
                                                    "destinations (repeatable, 0 disables)")
@click.option('--nmea-rate', multiple=True, help="NMEA rate NAME=HZ for --nmea destinations "
                                                 "(repeatable, 0 disables)")
@click.option('--system-id', type=int, default=1, show_default=True, help="MAVLink system id of --mavlink destinations")
@click.option('--component-id', type=int, default=None, help="MAVLink component id (default 197)")
@geometry_options
@initial_state_options
@click.option('--preset', default=None, help="sensor preset of the block (ADC scale, filter tuning)")
@click.option('--aid', default=None, help="aids: comma list of baro,mag,gnss,airspeed or 'none' "
                                          "(default all)")
@click.option('--simulated/--no-simulated', 'simulated', default=False, help="set the SIMULATED status bit")
@click.option('--nice', type=int, default=None, help="nice value of the service (lower = higher CPU "
                                                     "priority; negative needs CAP_SYS_NICE)")
@click.option('--realtime', 'realtime', type=int, default=None,
              help="run under SCHED_FIFO at this "
                   "priority (1-99; needs CAP_SYS_NICE or RLIMIT_RTPRIO)")
@click.option('--cpu-latency-us', 'cpu_latency_us', type=int, default=None,
              help="hold a CPU wake-up "
                   "latency request (µs, Linux PM QoS) while serving; 0 = "
                   "idle CPUs poll instead of halting (needs root)")
@click.option('--exit-after', type=float, default=None, help="stop after this many seconds")
@click.option('--idle-exit', type=float, default=None, help="stop after this many seconds without input "
                                                            "(once input has started)")
@click.option('--stats-json', type=click.Path(path_type=Path), default=None,
              help="write the final counters as JSON here")
@click.option('--quiet/--no-quiet', 'quiet', default=False,
              help="no per-second health line (start, stop and errors only)")
@click.option('--overwrite', 'overwrite', is_flag=True, default=False, help="replace an existing --stats-json file")
def serve(
    config, listen, nav, mavlink, nmea, output, nav_rate, mavlink_rate, nmea_rate, system_id,
    component_id, geometry, alpha, beta, mounting, lat, lon, alt, roll, pitch, heading, preset, aid,
    simulated, nice, realtime, cpu_latency_us, exit_after, idle_exit, stats_json, quiet, overwrite,
) -> None:
    """Real-time navigation computer: sensor-bus packets over UDP in; binary, MAVLink 2
    and NMEA 0183 navigation out. Stops cleanly on SIGINT/SIGTERM."""
    from redins.cli.nav import _parse_aids
    from redins.io.logio import check_output
    from redins.realtime.server import NavServer, load_serve_config

    from redins.core.errors import ConfigError

    for name, v in (("--exit-after", exit_after), ("--idle-exit", idle_exit)):
        if v is not None and not v >= 0:
            raise ConfigError(f"{name} {v}: must be a non-negative number of seconds")
    if stats_json is not None:  # checked now: the counters must not be lost at shutdown
        check_output(stats_json, overwrite, inputs=[config], option="--stats-json")
    _setup_logging(quiet)
    outs = _outputs(nav, nav_rate, mavlink, mavlink_rate, system_id, component_id, nmea, nmea_rate, output)
    aids = _parse_aids(aid)
    nav_over = {"preset": preset}
    if aids is not None:
        nav_over["aids"] = list(aids)
    overrides = {
        "server": {"listen": listen, "simulated": True if simulated else None, "nice": nice,
                   "realtime_priority": realtime, "cpu_latency_us": cpu_latency_us},
        "outputs": outs,
        "geometry": {"gyro": geometry, "accel": geometry, "alpha_deg": alpha, "beta_deg": beta,
                     "mounting": mounting},
        "initial": {"lat": lat, "lon": lon, "alt": alt, "roll": roll, "pitch": pitch, "heading": heading},
        "nav": nav_over,
    }
    cfg = load_serve_config(config, overrides)
    srv = NavServer(cfg)
    srv.bind()

    def on_signal(signum, _frame):
        logging.getLogger("redins.serve").info("serve: %s received, stopping", signal.Signals(signum).name)
        srv.stop()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    srv.serve_forever(exit_after=exit_after, idle_exit=idle_exit, stats_path=stats_json)

@click.argument('scenario', required=False, default="short")
@click.option('--to', 'to', default="127.0.0.1:14660", show_default=True, help="navigation computer udp:HOST:PORT")
@click.option('--speed', type=float, default=1.0, show_default=True,
              help="1 = real time, X = X times faster, 0 = as fast as possible")
@click.option('--seed', type=int, default=0, show_default=True, help="seed of the simulation")
@click.option('--duration', type=float, default=None, help="emulate only the first DURATION seconds of flight")
@click.option('--preset', default=None, help="sensor preset (default: the scenario's)")
@click.option('--geometry', 'geometry', default=None, help="geometry of gyros and accels")
@click.option('--fault', multiple=True, help="extra sensor fault kind:index:type:t_start"
                                             "[:magnitude[:t_end]] or JSON (repeatable)")
@click.option('--loss', type=float, default=0.0, show_default=True, help="probability that a packet is lost")
@click.option('--corrupt', type=float, default=0.0, show_default=True,
              help="probability that a packet has one bit flipped")
@click.option('--duplicate', type=float, default=0.0, show_default=True, help="probability that a packet is sent twice")
@click.option('--reorder', type=float, default=0.0, show_default=True,
              help="probability that a packet comes after the next of its type")
@click.option('--restart-at', type=float, default=None, help="sensor-unit restart at this flight time, s")
@click.option('--impair-seed', type=int, default=0, show_default=True, help="seed of the impairments")
@click.option('--batch', type=int, default=1, show_default=True,
              help="IMU samples per datagram, aligned on the ADC counter (1 = one "
                   "datagram per sample; 10 = one per 10 ms epoch at 1 kHz)")
@click.option('--max-datagram', type=int, default=1472, show_default=True, help="datagram size limit, bytes")
@click.option('--write-config', type=click.Path(path_type=Path), default=None,
              help="write the serve TOML (tables geometry, "
                   "initial, nav) of this block and exit")
@click.option('--stats-json', type=click.Path(path_type=Path), default=None,
              help="write what was sent and injected as JSON here")
@click.option('--overwrite', 'overwrite', is_flag=True, default=False, help="replace an existing --write-config or "
                                                                            "--stats-json file")
@click.option('--auth', 'auth', is_flag=True, default=False,
              help="with --write-config: authenticated frames, a new "
                   "random key written into the config ([server] auth_key)")
@click.option('--auth-key-file', 'auth_key_file', type=click.Path(path_type=Path), default=None,
              help="send authenticated frames "
                   "with the key of this serve TOML ([server] auth_key) or "
                   "file of hex digits")
def emulate(
    scenario, to, speed, seed, duration, preset, geometry, fault, loss, corrupt, duplicate, reorder,
    restart_at, impair_seed, batch, max_datagram, write_config, stats_json, overwrite, auth,
    auth_key_file,
) -> None:
    """The sensor block: simulate SCENARIO on the ADC path and send its sensor-bus
    packets over UDP at real-time pace, optionally with loss, corruption,
    duplication, reordering and a restart.

    SCENARIO: scenario name (shipped) or TOML path"""
    from rich.console import Console

    from redins.realtime.emulator import Impairments, SensorUnitEmulator
    from redins.core.errors import ConfigError
    from redins.io.logio import check_output, write_text_atomic

    import math

    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise ConfigError(f"--duration {duration}: must be a positive number of seconds")
    if restart_at is not None and not (math.isfinite(restart_at) and restart_at > 0):
        raise ConfigError(f"--restart-at {restart_at}: must be a positive flight time, s")
    if seed < 0 or impair_seed < 0:
        raise ConfigError("--seed and --impair-seed are non-negative integers")
    src = Path(scenario) if Path(scenario).is_file() else None
    if write_config is not None:
        check_output(write_config, overwrite, inputs=[src], option="--write-config")
    if stats_json is not None:
        check_output(stats_json, overwrite, inputs=[src], option="--stats-json")

    key = None
    if auth and write_config is None:
        raise ConfigError("--auth: only with --write-config (it writes the new key there); to send "
                          "with a key use --auth-key-file")
    if auth:
        import secrets

        key = secrets.token_bytes(32)
    elif auth_key_file is not None:
        key = _read_auth_key(auth_key_file)
    try:
        imp = Impairments(loss, corrupt, duplicate, reorder, restart_at, impair_seed)
        emu = SensorUnitEmulator(scenario, seed, preset=preset, config=geometry,
                                 faults=[_fault(f) for f in fault or []], until=duration, speed=speed,
                                 impair=imp, batch=batch, max_datagram=max_datagram, auth_key=key)
    except ValueError as exc:
        raise ConfigError(f"emulate: {exc}") from None
    con = Console(stderr=True)
    if write_config is not None:
        import tomli_w

        write_text_atomic(write_config, tomli_w.dumps(emu.server_config()).encode())
        con.print(f"wrote {write_config}", highlight=False)
        return
    _emulate_send(con, emu, scenario, to, speed, stats_json)


def _emulate_send(con, emu, scenario: str, to: str, speed: float, stats_json: Optional[Path]) -> None:
    """Send the emulator's datagrams to ``to`` until done or SIGINT/SIGTERM; print and
    optionally write what was sent."""
    from redins.io.logio import write_text_atomic
    from redins.realtime.config import parse_endpoint

    addr = parse_endpoint(to, what="--to")
    stop = {"now": False}

    def on_signal(signum, _frame):
        stop["now"] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    con.print(f"emulate: {emu.sim.scenario.name or scenario}, {emu.until:.0f} s of flight → udp:{addr[0]}:"
              f"{addr[1]} at {'max' if speed == 0 else f'{speed:g}×'} speed", highlight=False)
    st = emu.run(addr, stop=lambda: stop["now"])
    d = st.as_dict()
    con.print(f"emulate: sent {st.datagrams} datagrams, {st.frames} frames, {st.bytes} bytes in "
              f"{st.wall_s:.2f} s; lost {st.lost} corrupted {st.corrupted} duplicated {st.duplicated} "
              f"reordered {st.reordered} restarts {st.restarts}; late sends {st.late_sends} "
              f"(max {st.max_late_s * 1e3:.2f} ms)", highlight=False)
    if stats_json is not None:
        d["expected_bus_counts"] = st.expected_bus_counts()
        write_text_atomic(stats_json, json.dumps(d, indent=1))


def _outputs(nav, nav_rate, mavlink, mavlink_rate, system_id, component_id, nmea, nmea_rate, output) -> list[dict]:
    """The ``[[outputs]]`` tables of the command-line destinations."""
    outs = []
    for to in nav or []:
        outs.append({"kind": "nav", "to": to, "rate_hz": nav_rate})
    for to in mavlink or []:
        outs.append({"kind": "mavlink", "to": to, "rates": _rates(mavlink_rate, "--mavlink-rate"),
                     "system_id": system_id, "component_id": component_id})
    for to in nmea or []:
        outs.append({"kind": "nmea", "to": to, "rates": _rates(nmea_rate, "--nmea-rate")})
    for spec in output or []:
        outs.append(_output(spec))
    return outs


def _output(spec: str) -> dict:
    """``KIND=udp:HOST:PORT`` → an ``[[outputs]]`` table; an unknown kind is refused naming
    the registered ones."""
    from redins.core.errors import ConfigError
    from redins.outputs.encoders import check_kind

    kind, sep, to = spec.partition("=")
    if not sep or not kind.strip() or not to.strip():
        raise ConfigError(f"--output '{spec}': expected KIND=udp:HOST:PORT, e.g. nmea=udp:127.0.0.1:10110")
    try:
        check_kind(kind.strip())
    except ConfigError as exc:
        raise ConfigError(f"--output '{spec}': {exc}") from None
    return {"kind": kind.strip(), "to": to.strip()}


def register(app: click.Group) -> None:
    """Register ``redins serve`` and ``redins emulate`` on the application."""
    app.command("serve")(serve)
    app.command("emulate")(emulate)
