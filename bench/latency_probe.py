"""A polling client's view of an HTTP endpoint, and how long this machine leaves a waking process waiting.

wrk applies a coordinated-omission correction at its own back-to-back rate (``stats_correct`` in its
``wrk.c``): one 100 ms pause of a 6,000 req/s loop becomes 600 synthetic slow samples. Its p99 then
describes a client that sends 6,000 requests a second, not an operator's UI polling a mission's status.
This probe is that client: it sends one request every ``1 / rate`` seconds on one keep-alive connection
and measures each latency from the *intended* send time (so a stall counts against every request it
delays, as wrk2 does, but at the polling rate).

The stall probe sleeps 1 ms at a time and records how late it wakes: on a shared virtual machine the
host can freeze a vCPU for tens of milliseconds, which no service running on it can hide.

``python -m bench.latency_probe http|stalls ...`` prints one JSON object (run as a separate process so
its timing does not share a GIL with the caller).
"""

from __future__ import annotations

import argparse
import http.client
import json
import subprocess
import sys
import time
from typing import Any
from urllib.parse import urlsplit

import numpy as np


def _percentiles(ms: np.ndarray) -> dict[str, float]:
    if not len(ms):
        return {"p50_ms": float("nan"), "p90_ms": float("nan"), "p99_ms": float("nan"), "max_ms": float("nan")}
    p50, p90, p99 = np.percentile(ms, [50, 90, 99])
    return {"p50_ms": round(float(p50), 2), "p90_ms": round(float(p90), 2), "p99_ms": round(float(p99), 2),
            "max_ms": round(float(ms.max()), 2)}


def poll(url: str, rate_hz: float, seconds: float) -> dict[str, Any]:
    """GET ``url`` every 1 / rate_hz s for ``seconds``; latency from the intended send time."""
    parts = urlsplit(url)
    conn = http.client.HTTPConnection(parts.hostname or "127.0.0.1", parts.port or 80, timeout=10)
    path = parts.path + (f"?{parts.query}" if parts.query else "")
    period = 1.0 / rate_hz
    n = max(1, round(seconds * rate_hz))
    latency = np.empty(n)
    service = np.empty(n)
    errors = 0
    start = time.perf_counter() + 0.05
    for i in range(n):
        due = start + i * period
        delay = due - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        sent = time.perf_counter()
        try:
            conn.request("GET", path)
            resp = conn.getresponse()
            resp.read()
            errors += resp.status >= 500
        except (OSError, http.client.HTTPException):
            errors += 1
            conn.close()
        done = time.perf_counter()
        latency[i] = (done - due) * 1e3
        service[i] = (done - sent) * 1e3
    conn.close()
    return {"requests": n, "rate_hz": rate_hz, "server_errors": errors, **_percentiles(latency),
            "response": _percentiles(service)}


def stalls(seconds: float, sleep_s: float = 0.001) -> dict[str, Any]:
    """How late 1 ms sleeps wake up: the scheduler's (and the host's) delays seen by a waking process."""
    late: list[float] = []
    end = time.perf_counter() + seconds
    while True:
        t0 = time.perf_counter()
        if t0 > end:
            break
        time.sleep(sleep_s)
        late.append((time.perf_counter() - t0 - sleep_s) * 1e3)
    ms = np.asarray(late)
    return {"wakeups": len(ms), "over_20ms": int((ms > 20).sum()), "over_50ms": int((ms > 50).sum()),
            "max_ms": round(float(ms.max()), 1), "late_share": round(float(ms[ms > 5].sum() / (seconds * 1e3)), 4)}


def spawn(*args: str) -> subprocess.Popen[str]:
    """Start a probe in its own process; ``collect`` reads its JSON result."""
    return subprocess.Popen([sys.executable, "-m", "bench.latency_probe", *args], stdout=subprocess.PIPE, text=True)


def collect(proc: subprocess.Popen[str], timeout: float) -> dict[str, Any]:
    out, _ = proc.communicate(timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"latency probe failed ({proc.returncode}): {out}")
    result: dict[str, Any] = json.loads(out)
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="what", required=True)
    p_http = sub.add_parser("http", help="poll one URL at a fixed rate")
    p_http.add_argument("url")
    p_http.add_argument("--rate", type=float, default=20.0, help="requests per second (default 20)")
    p_http.add_argument("--seconds", type=float, default=8.0)
    p_stall = sub.add_parser("stalls", help="measure late wake-ups of 1 ms sleeps")
    p_stall.add_argument("--seconds", type=float, default=8.0)
    args = parser.parse_args(argv)
    result = poll(args.url, args.rate, args.seconds) if args.what == "http" else stalls(args.seconds)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
