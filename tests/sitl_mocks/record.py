"""Record the conformance transcript of a real autopilot: ``python -m tests.sitl_mocks.record ardupilot|px4``.

Starts one SITL of the autopilot the way ``../shared/sitl/README.md`` says (ArduCopter as a UDP client
of 127.0.0.1; PX4 inside a private network namespace, this script re-executes itself under
``unshare --net``), runs the scripted exchanges of ``tests.sitl_mocks.conformance`` against it and
writes ``tests/data/conformance/<autopilot>.json`` with the autopilot's version. The builds come from
``ARDUPILOT_SITL`` / ``PX4_SITL``; ports 14800-14899 and SITL instance 20 (issue-13's range).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from tests.sitl_mocks.conformance import Script, Station, run

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data" / "conformance"
HOME = (47.397742, 8.545594, 488.0)
SPEEDUP = 5.0
PORT = 14810
INSTANCE = 20


@contextlib.contextmanager
def ardupilot(work: Path, speedup: float) -> Iterator[tuple[Station, str]]:
    build = Path(os.environ.get("ARDUPILOT_SITL", "/work/shared/sitl/ardupilot-copter-4.7.0-dev"))
    st = Station(listen_port=PORT, speedup=speedup)
    cmd = [str(build / "bin" / "arducopter"), "--model", "+", "--speedup", f"{speedup:g}",
           "--home", f"{HOME[0]},{HOME[1]},{HOME[2]},0", "--defaults", str(build / "defaults" / "copter.parm"),
           f"-I{INSTANCE}", "--sysid", "1", "--sim-address=127.0.0.1", "--serial0", f"udpclient:127.0.0.1:{PORT}"]
    log = open(work / "sitl.log", "w")  # noqa: SIM115
    proc = subprocess.Popen(cmd, cwd=work, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        yield st, "ArduCopter 4.7.0-dev (git 2598e9d4b2e7, ../shared/sitl)"
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(5)
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        st.close()
        log.close()


@contextlib.contextmanager
def px4(work: Path, speedup: float) -> Iterator[tuple[Station, str]]:
    build = Path(os.environ["PX4_SITL"])
    st = Station(listen_port=14550, speedup=speedup)  # PX4's GCS link sends to 14550 (private loopback)
    env = {**os.environ, "PX4_SYS_AUTOSTART": "10040", "PX4_SIMULATOR": "sihsim", "HEADLESS": "1",
           "PX4_HOME_LAT": str(HOME[0]), "PX4_HOME_LON": str(HOME[1]), "PX4_HOME_ALT": str(HOME[2]),
           "PX4_SIM_SPEED_FACTOR": f"{speedup:g}", "TMPDIR": str(work)}
    log = open(work / "sitl.log", "w")  # noqa: SIM115
    proc = subprocess.Popen([str(build / "bin" / "px4"), "-i", str(INSTANCE), "-d", str(build / "etc")],
                            cwd=work, env=env, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        yield st, "PX4 v1.16.0 (6ea353915, SIH quadcopter 10040, ../shared/sitl)"
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(5)
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        st.close()
        log.close()


def record(autopilot: str, speedup: float, out: Path, keep: bool) -> dict[str, Any]:
    work = Path(tempfile.mkdtemp(prefix=f"conformance-{autopilot}-"))
    start = ardupilot if autopilot == "ardupilot" else px4
    t0 = time.monotonic()
    try:
        with start(work, speedup) as (st, version):
            hb_deadline = time.monotonic() + 60
            while st.heartbeat is None and time.monotonic() < hb_deadline:
                st.recv(set(), 0.1)
            if st.heartbeat is None:
                raise RuntimeError(f"no heartbeat from {autopilot} SITL (log: {work / 'sitl.log'})")
            script = Script(st, autopilot, HOME)
            body = run(script, ready_timeout=240.0, log=lambda s: print(s, flush=True))
    finally:
        if not keep:
            shutil.rmtree(work, ignore_errors=True)
    transcript = {"autopilot": autopilot, "version": version, "speedup": speedup, "home": list(HOME),
                  "recorded": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                  "wall_s": round(time.monotonic() - t0, 1), **body}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(transcript, indent=1) + "\n")
    return transcript


def in_private_network(module: str, argv: list[str] | None) -> int | None:
    """Re-run ``python -m module argv`` inside ``unshare --net`` (loopback up) unless already there: the
    SITLs bind their UDP ports on every interface. Returns the child's exit code, or None when inside."""
    if os.environ.get("_SITL_NETNS") == "1":
        return None
    cmd = ["unshare", "--net", "sh", "-c", 'ip link set lo up && exec "$@"', "sh",
           sys.executable, "-m", module, *(argv if argv is not None else sys.argv[1:])]
    return subprocess.call(cmd, env={**os.environ, "_SITL_NETNS": "1"})


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("autopilot", choices=["ardupilot", "px4"])
    ap.add_argument("--speedup", type=float, default=SPEEDUP)
    ap.add_argument("--out", type=Path)
    ap.add_argument("--keep", action="store_true", help="keep the SITL's working folder and log")
    args = ap.parse_args(argv)
    if args.autopilot == "px4" and (code := in_private_network("tests.sitl_mocks.record", argv)) is not None:
        return code
    out = args.out or DATA / f"{args.autopilot}.json"
    record(args.autopilot, args.speedup, out, args.keep)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
