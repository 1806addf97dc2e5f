"""Real ArduCopter / PX4 SITL vehicles for tests and demos, as easy to use as ``MockFleet``.

    from sitl_mocks.sitl import SitlFleet, sitl_build

    with SitlFleet(2, "ardupilot", home=(47.397742, 8.545594, 488.0), first_instance=1,
                   speedup=5, artifacts=Path("artifacts/sitl")) as fleet:
        fleet.urls          # GCS connection URLs (MAVSDK forms), one per vehicle
        fleet.system_ids    # their MAVLink system ids (instance + 1)
        fleet.vehicles[0].telemetry("GLOBAL_POSITION_INT")   # what the vehicle itself reported
        fleet.vehicles[0].home                               # HOME_POSITION it reported (lat, lon, alt AMSL)

API (kept small and stable; other branches build on it):

- ``SitlFleet(count, autopilot, home=..., *, homes=None, first_instance=1, base_port=14600, speedup=5.0,
  artifacts=None, workdir=None, ready_timeout=120.0, params=None)``: a context manager. ``__enter__``
  starts every vehicle and returns once each reports a 3D GPS fix and its home; ``__exit__`` stops them
  by PID and, when the block raised (or ``fleet.failed = True`` was set), first copies every working folder
  (autopilot logs, stdout, the recorded telemetry as ``telemetry.jsonl``) to ``artifacts``.
- ``fleet.urls`` / ``fleet.system_ids`` / ``fleet.vehicles`` (``SitlVehicle``: ``autopilot``, ``instance``,
  ``system_id``, ``url``, ``home``, ``workdir``, ``pid``, ``telemetry(*types)``, ``statustexts()``,
  ``send(msg)`` on the harness's own link).
- ``sitl_build(autopilot)``: the build folder from ``ARDUPILOT_SITL`` (``bin/arducopter``,
  ``defaults/copter.parm``) or ``PX4_SITL`` (``bin/px4``, ``etc/``); raises ``SitlUnavailable`` saying why.
- ``in_private_netns()``: whether this process runs in a network namespace of its own.

Links. ArduCopter runs as a UDP *client* of 127.0.0.1 only: ``--serial0`` sends to the GCS's port
``base_port + 4 i`` (URL ``udpin://127.0.0.1:P``), ``--serial1`` to the harness's telemetry port
``base_port + 4 i + 1``, ``--serial2`` to an unused ``+ 2``; its RC input (``+ 3``, the one socket
ArduPilot's SITL always binds on all interfaces) is only reachable inside the namespace the tests run in.
PX4 binds its UDP ports on all interfaces, so the harness refuses to start it unless this process is in a
private network namespace (``unshare --net``; loopback is brought up here when it is down). PX4 sends each
UDP link to the first peer it hears from, for good (its "partner IP"), so a GCS that reconnects from a new
port would never hear it again: the GCS therefore listens where PX4's API link sends
(``udpin://127.0.0.1:14540+N``, MAVSDK's usual PX4 URL) and the harness, which never reconnects, talks to
its GCS link (``18570+N``). The start-up scripts are copied into the working folder so that instances
above 9 get their own API port too (stock PX4 sends them all to 14549), and the API link's high-rate
attitude / IMU streams (``PX4_API_QUIET``) are off; GLOBAL_POSITION_INT, HEARTBEAT, MISSION_CURRENT and the
rest stream as stock.
PX4 keeps ``/tmp/px4_lock-N`` / ``/tmp/px4-sock-N`` at fixed paths (it ignores TMPDIR), so each PX4 runs
in a private mount namespace with a tmpfs of its own on ``/tmp``: runs with the same instance number
never collide (without the privilege to do that the instance's lock is checked and a held one refused).

Telemetry: the harness's own link records HEARTBEAT (mode), GLOBAL_POSITION_INT, MISSION_CURRENT,
STATUSTEXT, HOME_POSITION, GPS_RAW_INT and EXTENDED_SYS_STATE with the wall time (``time.monotonic``)
and the vehicle's own boot time, independent of anything the GCS does. Stock pymavlink only: nothing of
``gcs/`` or ``planner/`` is imported.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import ardupilotmega as mavlink

Autopilot = Literal["ardupilot", "px4"]
Home = tuple[float, float, float]

DEFAULT_HOME: Home = (47.397742, 8.545594, 488.0)
RECORDED = frozenset({"HEARTBEAT", "GLOBAL_POSITION_INT", "MISSION_CURRENT", "STATUSTEXT", "HOME_POSITION",
                      "GPS_RAW_INT", "EXTENDED_SYS_STATE"})
HARNESS_SYSTEM_ID = 254
HARNESS_COMPONENT_ID = 191  # MAV_COMP_ID_ONBOARD_COMPUTER: not a GCS, so it never counts as one
PX4_GCS_LINK = 18570  # + instance: PX4's "GCS" link (etc/init.d-posix/px4-rc.mavlink), read by the harness
PX4_API_REMOTE = 14540  # + instance: where its API / offboard link sends: the GCS listens there
# sim-time intervals the harness asks for on its link (µs); PX4's onboard link streams heavy messages
# at hundreds of Hz that nothing here reads: they are switched off to spare the two CI cores
STREAMS_US = {"GLOBAL_POSITION_INT": 50_000, "MISSION_CURRENT": 200_000, "GPS_RAW_INT": 500_000,
              "EXTENDED_SYS_STATE": 200_000, "HEARTBEAT": 1_000_000}
PX4_SILENCED = ("ATTITUDE", "ATTITUDE_QUATERNION", "ATTITUDE_TARGET", "HIGHRES_IMU", "ODOMETRY", "TIMESYNC",
                "LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED", "SERVO_OUTPUT_RAW", "VFR_HUD", "ALTITUDE",
                "DISTANCE_SENSOR", "SYS_STATUS", "PING", "SYSTEM_TIME")


class SitlUnavailable(RuntimeError):
    """The build, the privileges or the namespace a SITL needs are missing (the message says which)."""


class SitlError(RuntimeError):
    """A SITL started but did not get ready or died (the message names the log to read)."""


@dataclass(frozen=True)
class Record:
    """One message the vehicle sent on the harness's link."""

    wall: float  # time.monotonic() when it arrived
    boot_ms: int | None  # the vehicle's time_boot_ms (simulated time), when the message has one
    type: str
    fields: dict[str, Any]


def sitl_build(autopilot: Autopilot) -> Path:
    """The SITL build folder for ``autopilot`` from the environment; raises SitlUnavailable naming what is missing."""
    var, needed = (("ARDUPILOT_SITL", ("bin/arducopter", "defaults/copter.parm")) if autopilot == "ardupilot"
                   else ("PX4_SITL", ("bin/px4", "etc")))
    value = os.environ.get(var)
    if not value:
        raise SitlUnavailable(f"{var} is not set (the folder with {' and '.join(needed)})")
    root = Path(value).resolve()
    missing = [p for p in needed if not (root / p).exists()]
    if missing:
        raise SitlUnavailable(f"{var}={value}: no {', '.join(missing)} there")
    return root


def in_private_netns() -> bool:
    """True when this process's network namespace is not the host's (the one of PID 1).

    Where PID 1's namespace cannot be read (a container), a namespace whose only interface is the
    loopback counts as private: nothing bound in it is reachable from any network.
    """
    try:
        return os.readlink("/proc/self/ns/net") != os.readlink("/proc/1/ns/net")
    except OSError:
        pass
    try:
        return all(name == "lo" for _, name in socket.if_nameindex())
    except OSError:
        return False


def _loopback_up() -> None:
    """A fresh ``unshare --net`` has its loopback down: bring it up (idempotent; SIOCSIFFLAGS, as ``ip link
    set lo up`` does, since /sys shows the host's view of the interfaces)."""
    siocgifflags, siocsifflags, iff_up = 0x8913, 0x8914, 0x1
    with contextlib.suppress(OSError), socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        req = struct.pack("16sH14x", b"lo", 0)
        flags = struct.unpack("16sH14x", fcntl.ioctl(sock.fileno(), siocgifflags, req))[1]
        if not flags & iff_up:
            fcntl.ioctl(sock.fileno(), siocsifflags, struct.pack("16sH14x", b"lo", flags | iff_up))


# Runs as ``python -c`` in front of PX4: a private mount namespace with its own tmpfs on /tmp (PX4's lock
# and socket files), the folders PX4 needs under /tmp bound back at their own paths, then exec PX4.
_PRIVATE_TMP_EXEC = r"""
import ctypes, os, sys
libc = ctypes.CDLL(None, use_errno=True)
def ok(r, what):
    if r != 0:
        e = ctypes.get_errno()
        raise SystemExit(f"sitl private /tmp: {what}: {os.strerror(e)}")
work, keep, argv = sys.argv[1], sys.argv[2].split(os.pathsep), sys.argv[3:]
ok(libc.unshare(0x00020000), "unshare(CLONE_NEWNS)")
ok(libc.mount(None, b"/", None, 16384 | (1 << 18), None), "make / private")
old = os.open("/tmp", os.O_RDONLY | os.O_DIRECTORY)
ok(libc.mount(b"sitl-tmp", b"/tmp", b"tmpfs", 0, b"size=32m,mode=1777"), "tmpfs on /tmp")
for p in sorted(set(keep)):
    if p.startswith("/tmp/"):
        os.makedirs(p, exist_ok=True)
        ok(libc.mount(f"/proc/self/fd/{old}/{p[5:]}".encode(), p.encode(), None, 4096, None), "bind " + p)
os.close(old)
os.chdir(work)
os.execv(argv[0], argv)
"""


def _can_private_tmp() -> bool:
    """Whether this process may make mount namespaces (root, or CAP_SYS_ADMIN)."""
    return os.geteuid() == 0


def _px4_lock_held(instance: int) -> bool:
    """Whether another PX4 of this instance number holds ``/tmp/px4_lock-N`` (host /tmp)."""
    path = Path(f"/tmp/px4_lock-{instance}")
    if not path.exists():
        return False
    try:
        with path.open("a") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            fcntl.flock(fh, fcntl.LOCK_UN)
    except BlockingIOError:
        return True
    except OSError:
        return False
    return False


# High-rate streams of PX4's API link that no GCS function here reads; at a 5x speed-up they are about 70 %
# of its ~1700 messages per wall second, which the GCS would decode on CI's two cores for nothing.
PX4_API_QUIET = ("ATTITUDE", "ATTITUDE_QUATERNION", "ATTITUDE_TARGET", "HIGHRES_IMU", "ODOMETRY", "ALTITUDE",
                 "DISTANCE_SENSOR", "SERVO_OUTPUT_RAW", "VFR_HUD")


def _px4_etc(source: Path, dest: Path) -> Path:
    """A private copy of PX4's start-up scripts: every instance's API link sends to 14540 + N, minus the
    ``PX4_API_QUIET`` streams.

    Stock ``px4-rc.mavlink`` sends instances above 9 to one shared port 14549; the GCS listens on the
    instance's own port, so that one line is dropped. Mission, parameter and mode handling are untouched.
    """
    shutil.copytree(source, dest, symlinks=True)
    rc = dest / "init.d-posix" / "px4-rc.mavlink"
    if rc.exists():
        lines = [line for line in rc.read_text().splitlines() if "udp_offboard_port_remote=14549" not in line]
        out: list[str] = []
        for line in lines:
            out.append(line)
            if line.startswith("mavlink start") and "$udp_offboard_port_local" in line:
                out += [f"mavlink stream -u $udp_offboard_port_local -s {name} -r 0" for name in PX4_API_QUIET]
        rc.write_text("\n".join(out) + "\n")
    return dest


@dataclass
class SitlVehicle:
    """One running SITL: its process, its links and what it reported on the harness's link."""

    autopilot: Autopilot
    instance: int
    system_id: int
    home_requested: Home
    workdir: Path
    url: str  # the GCS's connection URL (MAVSDK form)
    telemetry_port: int  # ArduCopter: the harness listens here; PX4: the vehicle's GCS-link port
    process: subprocess.Popen[bytes] | None = None
    home: Home | None = None  # HOME_POSITION as the vehicle reported it (lat, lon, alt AMSL)
    gps_fix: int = 0
    _records: list[Record] = field(default_factory=list)
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _sock: socket.socket | None = None
    _peer: tuple[str, int] | None = None
    _mav: Any = None
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None

    @property
    def pid(self) -> int | None:
        return self.process.pid if self.process is not None else None

    def telemetry(self, *types: str) -> list[Record]:
        """The recorded messages (a copy), only of ``types`` when given."""
        with self._lock:
            return [r for r in self._records if not types or r.type in types]

    def statustexts(self) -> list[str]:
        return [str(r.fields.get("text", "")) for r in self.telemetry("STATUSTEXT")]

    def send(self, msg: Any) -> None:
        """Send a pymavlink message (stock dialect) to the vehicle on the harness's link."""
        if self._sock is None or self._peer is None:
            return
        with contextlib.suppress(OSError):
            self._sock.sendto(msg.pack(self._mav), self._peer)

    # --- the harness's link -----------------------------------------------------------------

    def _open_link(self) -> None:
        self._mav = mavlink.MAVLink(None, srcSystem=HARNESS_SYSTEM_ID, srcComponent=HARNESS_COMPONENT_ID)
        self._mav.robust_parsing = True
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if self.autopilot == "ardupilot":
            sock.bind(("127.0.0.1", self.telemetry_port))  # ArduCopter's --serial1 sends here
        else:
            sock.bind(("127.0.0.1", 0))
            self._peer = ("127.0.0.1", self.telemetry_port)  # PX4 answers whoever talks to its port
        sock.settimeout(0.1)
        self._sock = sock
        self._thread = threading.Thread(target=self._read, name=f"sitl-{self.autopilot}-{self.instance}",
                                        daemon=True)
        self._thread.start()

    def _read(self) -> None:
        assert self._sock is not None
        next_beat = 0.0
        next_ask = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_beat:
                next_beat = now + 1.0
                self.send(mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                    mavlink.MAV_STATE_ACTIVE, 3))
            if now >= next_ask and self._peer is not None:
                next_ask = now + (2.0 if self.home is None else 30.0)
                self._ask_streams()
            try:
                data, peer = self._sock.recvfrom(65535)
            except TimeoutError:
                continue
            except OSError:
                return
            self._peer = peer
            try:
                msgs = self._mav.parse_buffer(data) or []
            except Exception:  # a corrupt datagram: mavlink's parser raises on some
                continue
            for msg in msgs:
                self._record(msg)

    def _ask_streams(self) -> None:
        def interval(name: str, us: float) -> None:
            msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{name}")
            self.send(mavlink.MAVLink_command_long_message(
                self.system_id, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, us, 0, 0, 0, 0, 0))

        for name, us in STREAMS_US.items():
            interval(name, us)
        if self.autopilot == "px4":
            for name in PX4_SILENCED:
                interval(name, -1)
        self.send(mavlink.MAVLink_command_long_message(
            self.system_id, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, mavlink.MAVLINK_MSG_ID_HOME_POSITION,
            0, 0, 0, 0, 0, 0))

    def _record(self, msg: Any) -> None:
        kind = msg.get_type()
        if kind not in RECORDED or msg.get_srcSystem() != self.system_id:
            return
        if kind == "HEARTBEAT" and msg.type in (mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER):
            return
        if kind == "HOME_POSITION":
            self.home = (msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)
        elif kind == "GPS_RAW_INT":
            self.gps_fix = int(msg.fix_type)
        fields = {k: v for k, v in msg.to_dict().items() if k != "mavpackettype"}
        boot = fields.get("time_boot_ms")
        rec = Record(time.monotonic(), int(boot) if boot is not None else None, kind, fields)
        with self._lock:
            self._records.append(rec)

    def _close_link(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._sock is not None:
            self._sock.close()

    def write_telemetry(self, path: Path) -> None:
        with path.open("w") as fh:
            for r in self.telemetry():
                fh.write(json.dumps({"wall": r.wall, "boot_ms": r.boot_ms, "type": r.type,
                                     "fields": r.fields}, default=str) + "\n")


def _check_fleet(
    count: int, autopilot: str, homes: Sequence[Home] | None, first_instance: int, speedup: float
) -> None:
    """``ValueError`` naming the first argument of a ``SitlFleet`` that cannot be."""
    if count < 1:
        raise ValueError("count must be >= 1")
    if autopilot not in ("ardupilot", "px4"):
        raise ValueError(f"autopilot must be ardupilot or px4, not {autopilot!r}")
    if homes is not None and len(homes) != count:
        raise ValueError(f"homes has {len(homes)} entries for {count} vehicles")
    if first_instance < 0 or first_instance + count - 1 > 254:
        raise ValueError("instances must be 0..254 (system id = instance + 1)")
    if speedup <= 0:
        raise ValueError("speedup must be positive")


class SitlFleet:
    """``count`` real SITL vehicles of one autopilot, instances ``first_instance`` onwards (see the module doc)."""

    def __init__(
        self,
        count: int,
        autopilot: Autopilot,
        home: Home = DEFAULT_HOME,
        *,
        homes: Sequence[Home] | None = None,
        first_instance: int = 1,
        base_port: int = 14600,
        speedup: float = 5.0,
        artifacts: Path | str | None = None,
        workdir: Path | str | None = None,
        ready_timeout: float = 120.0,
        params: Mapping[str, float] | None = None,
    ) -> None:
        _check_fleet(count, autopilot, homes, first_instance, speedup)
        self.autopilot: Autopilot = autopilot
        self.build = sitl_build(autopilot)
        if autopilot == "px4" and not in_private_netns():
            raise SitlUnavailable("PX4 SITL binds its UDP ports on all interfaces: run it (and whatever talks to "
                                  "it) in a private network namespace, e.g. `unshare --net` with loopback up")
        self.speedup = speedup
        self.ready_timeout = ready_timeout
        self.params = dict(params or {})
        self.artifacts = Path(artifacts) if artifacts is not None else None
        self.failed = False  # set by a test (or its fixture) to keep the logs even without an exception
        self._own_root = workdir is None
        self.root = Path(workdir) if workdir is not None else Path(tempfile.mkdtemp(prefix=f"sitl-{autopilot}-"))
        self.root.mkdir(parents=True, exist_ok=True)
        self.vehicles = [self._vehicle(i, first_instance + i, tuple(homes[i]) if homes is not None else tuple(home),
                                       base_port) for i in range(count)]
        self._base_port = base_port

    def _vehicle(self, i: int, n: int, where: tuple[float, ...], base_port: int) -> SitlVehicle:
        """Vehicle ``i`` (instance ``n``, system id n + 1) in a fresh work folder, with its link's ports."""
        work = self.root / f"{self.autopilot}-{n}"
        if work.exists():
            shutil.rmtree(work)  # a fresh folder: an old eeprom.bin / parameters.bson keeps old parameters
        work.mkdir(parents=True)
        if self.autopilot == "ardupilot":
            url, tport = f"udpin://127.0.0.1:{base_port + 4 * i}", base_port + 4 * i + 1
        else:
            url, tport = f"udpin://127.0.0.1:{PX4_API_REMOTE + n}", PX4_GCS_LINK + n
        home = (float(where[0]), float(where[1]), float(where[2]))
        return SitlVehicle(self.autopilot, n, n + 1, home, work, url, tport)

    @property
    def urls(self) -> list[str]:
        return [v.url for v in self.vehicles]

    @property
    def system_ids(self) -> list[int]:
        return [v.system_id for v in self.vehicles]

    # --- start / stop -----------------------------------------------------------------------

    def _command(self, v: SitlVehicle, index: int) -> tuple[list[str], dict[str, str]]:
        env = dict(os.environ)
        lat, lon, alt = v.home_requested
        if self.autopilot == "ardupilot":
            defaults = [str(self.build / "defaults" / "copter.parm")]
            if self.params:
                extra = v.workdir / "extra.parm"
                extra.write_text("".join(f"{k} {val:g}\n" for k, val in self.params.items()))
                defaults.append(str(extra))
            p = self._base_port + 4 * index
            return [str(self.build / "bin" / "arducopter"), "--model", "+", "--speedup", f"{self.speedup:g}",
                    "--home", f"{lat:.7f},{lon:.7f},{alt:.2f},0", "--defaults", ",".join(defaults),
                    "-I", str(v.instance), "--sysid", str(v.system_id), "--sim-address=127.0.0.1",
                    "--serial0", f"udpclient:127.0.0.1:{p}", "--serial1", f"udpclient:127.0.0.1:{p + 1}",
                    "--serial2", f"udpclient:127.0.0.1:{p + 2}", "--rc-in-port", str(p + 3)], env
        env.update(PX4_SYS_AUTOSTART="10040", PX4_SIMULATOR="sihsim", HEADLESS="1",
                   PX4_HOME_LAT=f"{lat:.7f}", PX4_HOME_LON=f"{lon:.7f}", PX4_HOME_ALT=f"{alt:.2f}",
                   PX4_SIM_SPEED_FACTOR=f"{self.speedup:g}")
        for k, val in self.params.items():
            env[f"PX4_PARAM_{k}"] = f"{val:g}"
        etc = _px4_etc(self.build / "etc", v.workdir / "px4-etc")
        px4 = [str(self.build / "bin" / "px4"), "-d", str(etc), "-i", str(v.instance)]
        if _can_private_tmp():
            keep = os.pathsep.join((str(v.workdir.resolve()), str(self.build)))
            return [sys.executable, "-c", _PRIVATE_TMP_EXEC, str(v.workdir.resolve()), keep, *px4], env
        if _px4_lock_held(v.instance):
            raise SitlUnavailable(f"PX4 instance {v.instance} is running already (/tmp/px4_lock-{v.instance} "
                                  "held) and no private /tmp can be made: pick another first_instance")
        return px4, env

    def start(self) -> SitlFleet:
        if in_private_netns():
            _loopback_up()
        try:
            for i, v in enumerate(self.vehicles):
                cmd, env = self._command(v, i)
                v._open_link()  # before the vehicle starts, so its first messages are recorded
                with (v.workdir / "stdout.txt").open("wb") as out:
                    v.process = subprocess.Popen(cmd, cwd=v.workdir, env=env, stdout=out, stderr=subprocess.STDOUT,
                                                 stdin=subprocess.DEVNULL, start_new_session=True)
            self._wait_ready()
        except BaseException:
            self.failed = True
            self.stop()
            raise
        return self

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + self.ready_timeout
        while True:
            pending = [v for v in self.vehicles if v.home is None or v.gps_fix < 3]
            if not pending:
                return
            for v in self.vehicles:
                if v.process is not None and v.process.poll() is not None:
                    raise SitlError(f"{self.autopilot} instance {v.instance} exited with {v.process.returncode} "
                                    f"before it was ready (see {v.workdir / 'stdout.txt'})")
            if time.monotonic() > deadline:
                what = "; ".join(f"instance {v.instance}: gps fix {v.gps_fix}, home "
                                 f"{'yes' if v.home else 'no'}, {len(v.telemetry())} messages" for v in pending)
                raise SitlError(f"{self.autopilot} SITL not ready in {self.ready_timeout:g} s ({what})")
            time.sleep(0.2)

    def stop(self, keep_logs: bool | None = None) -> None:
        """Stop every process by its PID (SIGTERM, then SIGKILL), keep the logs when asked or failed."""
        for v in self.vehicles:
            p = v.process
            if p is not None and p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGTERM)  # its own session: the process and its children
        for v in self.vehicles:
            p = v.process
            if p is None:
                continue
            try:
                p.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=5.0)
            v._close_link()
        keep = self.failed if keep_logs is None else keep_logs
        if keep and self.artifacts is not None:
            self.keep_logs(self.artifacts)
        if self._own_root:
            shutil.rmtree(self.root, ignore_errors=True)

    def keep_logs(self, dest: Path) -> Path:
        """Copy every vehicle's working folder (logs, stdout, telemetry.jsonl) under ``dest``; returns it."""
        dest.mkdir(parents=True, exist_ok=True)
        for v in self.vehicles:
            with contextlib.suppress(OSError):
                v.write_telemetry(v.workdir / "telemetry.jsonl")
            target = dest / v.workdir.name
            if target.exists():
                shutil.rmtree(target, ignore_errors=True)
            shutil.copytree(v.workdir, target, symlinks=True, ignore_dangling_symlinks=True,
                            ignore=shutil.ignore_patterns("terrain", "dataman", "eeprom.bin"))
        return dest

    def __enter__(self) -> SitlFleet:
        return self.start()

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is not None:
            self.failed = True
        self.stop()
