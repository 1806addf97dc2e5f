"""Service under load, measured with wrk: read-endpoint latency while plans run, and 20 missions at once.

Runs ``gcs serve`` as its own process (SQLite, 2 planning workers, the real pipeline) on 127.0.0.1 and:

1. baseline: wrk on GET /v1/missions/{id}, GET /v1/missions and GET /v1/missions/{id}/plan, idle;
2. two plans running: the same status reads while exactly two plans are in their worker processes
   (the target: p99 of GET /v1/missions/{id} under 50 ms);
3. 20 ``demo`` missions POSTed at once: every one must finish; planning throughput, and the read
   endpoints' latency measured by wrk while the 20 are queued and planning;
4. 200 event streams: the 20 Hz status-read probe with 200 SSE streams open (watching missions that
   are queued, in a separate client process) against the same run's probe idle and with the same
   plans running but no streams.

``--quick`` sends 6 missions and runs wrk for 3 s per measurement; ``--only streams`` runs phase 4 alone
(no wrk needed; ``--service-root DIR`` serves another checkout, e.g. the code before a change). Every
request goes to loopback only; each run is bounded in time. Writes docs/bench/service_load.md and .json.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import datetime as dt
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx

from bench.common import machine
from bench.latency_probe import collect, spawn

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "docs" / "bench"
PROBE_HZ = 20.0  # an operator UI polling a mission's status
STREAMS = 200  # event streams held open in phase 4
_UNIT = {"us": 1e-3, "ms": 1.0, "s": 1e3, "m": 60e3}

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _ms(text: str) -> float:
    m = re.fullmatch(r"([\d.]+)(us|ms|s|m)", text.strip())
    if not m:
        raise ValueError(f"cannot read wrk latency {text!r}")
    return float(m.group(1)) * _UNIT[m.group(2)]


def wrk(url: str, seconds: float, connections: int, threads: int = 2) -> dict[str, float]:
    """One bounded wrk run; p50 / p90 / p99 in ms, requests per second, and non-2xx responses."""
    exe = shutil.which("wrk")
    if exe is None:
        raise SystemExit("wrk is not installed: `make chromium` (or apt-get install wrk) installs it")
    out = subprocess.run(
        [exe, f"-t{min(threads, connections)}", f"-c{connections}", f"-d{max(1, round(seconds))}s", "--latency",
         "--timeout", "5s", url],
        capture_output=True, text=True, timeout=seconds + 30, check=True,
    ).stdout
    pct = dict(re.findall(r"^\s+(50|75|90|99)%\s+(\S+)$", out, re.MULTILINE))
    rps = re.search(r"Requests/sec:\s+([\d.]+)", out)
    non2xx = re.search(r"Non-2xx or 3xx responses:\s+(\d+)", out)
    total = re.search(r"(\d+) requests in", out)
    if not pct or rps is None or total is None:
        raise RuntimeError(f"unexpected wrk output:\n{out}")
    return {
        "p50_ms": _ms(pct["50"]), "p90_ms": _ms(pct["90"]), "p99_ms": _ms(pct["99"]), "rps": float(rps.group(1)),
        "requests": int(total.group(1)), "non_2xx": int(non2xx.group(1)) if non2xx else 0,
    }


class Service:
    """``gcs serve`` in its own process over a fresh SQLite file."""

    def __init__(self, tmp: Path, root: Path = ROOT) -> None:
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        env = {**os.environ, "DATABASE_URL": f"sqlite:///{tmp / 'gcs.sqlite3'}", "GCS_PATH_DB_DIR": str(tmp / "pathdb"),
               "GCS_PLAN_WORKERS": "2", "GCS_QUEUE_LIMIT": "128", "GCS_LOG_LEVEL": "warning",
               "GCS_MAX_STREAMS_PER_CLIENT": str(STREAMS + 20),  # every stream comes from this one client
               "PYTHONPATH": str(root)}
        self.log = (tmp / "service.log").open("w")
        self.proc = subprocess.Popen([sys.executable, "-m", "gcs.cli", "serve", "--port", str(self.port)],
                                     env=env, stdout=self.log, stderr=subprocess.STDOUT, cwd=root)
        self.http = httpx.Client(base_url=self.url, timeout=30)
        self.probe_target = ""
        deadline = time.monotonic() + 60
        while True:
            try:
                if self.http.get("/healthz").status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            if self.proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"service did not start: {(tmp / 'service.log').read_text()}")
            time.sleep(0.1)

    def stop(self) -> None:
        self.http.close()
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
        self.log.close()

    def post(self, body: dict[str, Any]) -> tuple[str, float]:
        t0 = time.perf_counter()
        r = httpx.post(f"{self.url}/v1/missions", json=body, timeout=30)
        r.raise_for_status()
        return str(r.json()["id"]), (time.perf_counter() - t0) * 1e3

    def server_histogram(self, route: str) -> dict[float, float]:
        """Cumulative bucket counts of gcs_http_request_duration_seconds for GET ``route`` 200 (from /metrics)."""
        text = self.http.get("/metrics").text
        out: dict[float, float] = {}
        pat = re.compile(r'^gcs_http_request_duration_seconds_bucket\{(.*)\} (\S+)$', re.MULTILINE)
        for labels, value in pat.findall(text):
            lab = dict(re.findall(r'(\w+)="([^"]*)"', labels))
            if lab.get("method") == "GET" and lab.get("route") == route and lab.get("status") == "200":
                le = float("inf") if lab["le"] == "+Inf" else float(lab["le"])
                out[le] = out.get(le, 0.0) + float(value)
        return out

    def counts(self) -> dict[str, int]:
        h = self.http.get("/healthz").json()
        return {"queued": int(h["queued"]), "planning": int(h["planning"])}

    def wait_all(self, ids: list[str], timeout: float) -> dict[str, str]:
        deadline = time.monotonic() + timeout
        while True:
            states = {i: self.http.get(f"/v1/missions/{i}").json()["status"] for i in ids}
            if all(s in ("done", "failed", "cancelled") for s in states.values()) or time.monotonic() > deadline:
                return states
            time.sleep(0.5)


def _probes(url: str, mission_id: str, seconds: float) -> dict[str, Any]:
    """A 20 Hz polling client on the status read and on an unknown route (the framework alone: a JSON 404,
    no database), and the stall probe, all at once."""
    procs = {
        "status": spawn("http", f"{url}/v1/missions/{mission_id}", "--rate", str(PROBE_HZ), "--seconds", str(seconds)),
        "baseline": spawn("http", f"{url}/v1/no-such-route", "--rate", str(PROBE_HZ), "--seconds", str(seconds)),
        "stalls": spawn("stalls", "--seconds", str(seconds)),
    }
    return {name: collect(p, seconds + 60) for name, p in procs.items()}


def _mission(seed: int, name: str) -> dict[str, Any]:
    from planner.scenarios import generate

    body = generate("demo", seed).model_dump(mode="json", by_alias=True)
    body["name"] = name
    return body


async def _hold(base: str, ids: list[str], n: int, seconds: float) -> dict[str, Any]:
    """Open ``n`` event streams over ``ids`` (round robin), say 'ready' on stdout, hold them ``seconds``."""
    import httpx

    count = {"opened": 0, "refused": 0, "open": 0, "events": 0, "ended": 0}
    ready = asyncio.Event()
    limits = httpx.Limits(max_connections=n + 8, max_keepalive_connections=0)

    async def one(client: httpx.AsyncClient, k: int) -> None:
        url = f"/v1/missions/{ids[k % len(ids)]}/events"
        async with client.stream("GET", url, params={"max_seconds": seconds + 60}) as r:
            if r.status_code != 200:
                count["refused"] += 1
                await r.aread()
                return
            count["opened"] += 1
            count["open"] += 1
            if count["opened"] + count["refused"] >= n:
                ready.set()
            try:
                async for line in r.aiter_lines():
                    count["events"] += line.startswith("data:")
            finally:
                count["open"] -= 1
                count["ended"] += 1

    async with httpx.AsyncClient(base_url=base, timeout=httpx.Timeout(30.0, read=None), limits=limits) as client:
        tasks = [asyncio.create_task(one(client, k)) for k in range(n)]
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(ready.wait(), 120)
        print(json.dumps({"ready": count["opened"], "refused": count["refused"]}), flush=True)
        await asyncio.sleep(seconds)
        held = dict(count)
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
    return {"streams": n, "missions": len(ids), "opened": held["opened"], "refused": held["refused"],
            "open_at_end": held["open"], "ended_early": held["ended"], "events": held["events"]}


def _window(svc: Service, seconds: float) -> dict[str, Any]:
    """The 20 Hz probes for ``seconds``, and the service's own histogram of the status read over them."""
    route = "/v1/missions/{mission_id}"
    h0 = svc.server_histogram(route)
    probes = _probes(svc.url, svc.probe_target, seconds)
    h1 = svc.server_histogram(route)
    delta = {le: h1.get(le, 0.0) - h0.get(le, 0.0) for le in h1}
    total = delta.get(float("inf"), 0.0)
    within = {f"{le * 1e3:g}": round(n / total, 4) for le, n in sorted(delta.items()) if le != float("inf") and total}
    return {"probes": probes, "server_side": {"requests": int(total), "within_ms": within}, **svc.counts()}


def streams_phase(svc: Service, quick: bool) -> dict[str, Any]:
    """Status reads idle, with plans running and queued missions (no streams), and with 200 streams open
    on the queued missions, all in this run: p99s compared as ratios."""
    seconds = 5.0 if quick else 20.0
    out: dict[str, Any] = {"seconds": seconds, "idle": _window(svc, seconds)}
    n = 30 if quick else 110
    posted = [svc.post(_mission(500 + k, f"streamed-{k}"))[0] for k in range(n)]
    targets = posted[-30:]  # the last ones wait in the queue through both windows (~1 plan a second)
    deadline = time.monotonic() + 60
    while svc.counts()["planning"] < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    out["plans_no_streams"] = _window(svc, seconds)
    holder = subprocess.Popen(
        [sys.executable, "-m", "bench.service_load", "--hold-streams", str(STREAMS), "--seconds", str(seconds + 15),
         "--base", svc.url, *targets], stdout=subprocess.PIPE, text=True, cwd=ROOT,
    )
    assert holder.stdout is not None
    out["ready"] = json.loads(holder.stdout.readline() or "{}")
    out["plans_and_streams"] = _window(svc, seconds)
    held, _ = holder.communicate(timeout=seconds + 180)
    out["holder"] = json.loads(held.strip().splitlines()[-1]) if held.strip() else {}
    for mid in posted:  # nothing of this phase is left to plan
        svc.http.delete(f"/v1/missions/{mid}")
    return out


def run(quick: bool, only: str | None = None, root: Path = ROOT) -> dict[str, Any]:
    secs = 3.0 if quick else 8.0
    results: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="service_load_") as tmpdir:
        svc = Service(Path(tmpdir), root)
        try:
            warm, _ = svc.post(_mission(100, "warm-up"))
            svc.wait_all([warm], 300)
            svc.probe_target = warm
            if only == "streams":
                results["streams"] = streams_phase(svc, quick)
                return results
            reads = {
                "GET /v1/missions/{id}": f"{svc.url}/v1/missions/{warm}",
                "GET /v1/missions": f"{svc.url}/v1/missions?limit=20",
                "GET /v1/missions/{id}/plan": f"{svc.url}/v1/missions/{warm}/plan",
            }
            results["baseline"] = {name: wrk(url, secs, 4) for name, url in reads.items()}
            results["baseline_1"] = wrk(reads["GET /v1/missions/{id}"], secs, 1)
            results["two_plans"] = _two_plans_phase(svc, warm, reads, secs, quick)
            results["burst"] = _burst_phase(svc, reads, secs, 6 if quick else 20)
            results["streams"] = streams_phase(svc, quick)
        finally:
            svc.stop()
    return results


def _two_plans_phase(svc: Service, warm: str, reads: dict[str, str], secs: float, quick: bool) -> dict[str, Any]:
    """Reads while two plans are in flight: the queue kept fed so both workers stay busy through the wrk run."""
    feed = [svc.post(_mission(200 + k, f"busy-{k}"))[0] for k in range(10 if quick else 40)]
    deadline = time.monotonic() + 60
    while svc.counts()["planning"] < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    before = svc.counts()
    probes = _probes(svc.url, warm, 5.0 if quick else 20.0)
    route = "/v1/missions/{mission_id}"
    h0 = svc.server_histogram(route)
    busy = {str(c): wrk(reads["GET /v1/missions/{id}"], secs, c) for c in (1, 4)}
    h1 = svc.server_histogram(route)
    after = svc.counts()
    delta = {le: h1.get(le, 0.0) - h0.get(le, 0.0) for le in h1}
    total = delta.get(float("inf"), 0.0)
    out = {
        "planning_before": before["planning"], "planning_after": after["planning"], "by_connections": busy,
        "probes": probes,
        "server_side": {"requests": int(total),
                        "within_ms": {f"{le * 1e3:g}": round(n / total, 4)
                                      for le, n in sorted(delta.items()) if le != float("inf") and total}},
    }
    svc.wait_all(feed, 900)
    return out


def _burst_phase(svc: Service, reads: dict[str, str], secs: float, n_missions: int) -> dict[str, Any]:
    """``n_missions`` missions posted at once, reads while they plan, and how long until all are planned."""
    bodies = [_mission(seed, f"load-{seed}") for seed in range(1, n_missions + 1)]
    t0 = time.perf_counter()
    with ThreadPoolExecutor(max_workers=n_missions) as pool:
        posted = list(pool.map(svc.post, bodies))
    accept_ms = sorted(ms for _, ms in posted)
    ids = [i for i, _ in posted]
    under_load = {name: wrk(url, secs, 4) for name, url in reads.items()}
    states = svc.wait_all(ids, 1800)
    wall = time.perf_counter() - t0
    done = sum(1 for s in states.values() if s == "done")
    return {
        "missions": n_missions, "done": done, "states": sorted(set(states.values())),
        "wall_s": round(wall, 2), "missions_per_min": round(60 * done / wall, 2),
        "accept_ms_p50": round(accept_ms[len(accept_ms) // 2], 1), "accept_ms_max": round(accept_ms[-1], 1),
        "reads_under_load": under_load,
    }


def _row(name: str, r: dict[str, float], base: dict[str, float] | None = None) -> str:
    ratio = f"{r['p99_ms'] / base['p99_ms']:.1f}x" if base else "1.0x"
    return (f"| {name} | {r['rps']:.0f} | {r['p50_ms']:.2f} | {r['p90_ms']:.2f} | {r['p99_ms']:.2f} | {ratio} "
            f"| {r['non_2xx']} |")


def streams_report(st: dict[str, Any]) -> list[str]:
    idle = st["idle"]["probes"]["status"]["p99_ms"]
    rows = []
    for key, label in (("idle", "idle (no plans, no streams)"), ("plans_no_streams", "plans running, no streams"),
                       ("plans_and_streams", f"plans running, {STREAMS} streams open")):
        w = st[key]
        p = w["probes"]["status"]
        within = w["server_side"]["within_ms"]
        rows.append(f"| {label} | {w['planning']} / {w['queued']} | {p['p50_ms']} | {p['p99_ms']} | {p['max_ms']} "
                    f"| {p['p99_ms'] / idle:.1f}x | {w['probes']['baseline']['p99_ms']} "
                    f"| {within.get('10', 0) * 100:.1f} % | {p['server_errors']} |")
    h = st["holder"]
    return [
        f"## GET /v1/missions/{{id}} with {STREAMS} event streams open",
        "",
        f"{STREAMS} SSE streams (`GET /v1/missions/{{id}}/events`) over {h.get('missions')} queued missions, held by a "
        f"separate client process; a 20 Hz polling client on the status read ({st['seconds']:g} s per row, latency "
        "from the intended send time), all in one run. Streams opened: "
        f"{st['ready'].get('ready')} (refused {st['ready'].get('refused')}), still open at the end: "
        f"{h.get('open_at_end')}, events received: {h.get('events')}.",
        "",
        "| situation | planning / queued | p50 ms | p99 ms | max ms | p99 vs idle | framework-only p99 ms "
        "| server-side within 10 ms | 5xx |",
        "|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
    ]


_HEAD = "| endpoint | req/s | p50 ms | p90 ms | p99 ms | p99 vs idle | non-2xx |\n|---|---|---|---|---|---|---|"


def report(results: dict[str, Any], quick: bool, command: str) -> str:
    header = [
        f"- command: `{command}`" + (" (quick)" if quick else ""),
        f"- machine: {machine()}",
        f"- date: {dt.datetime.now(dt.UTC).strftime('%Y-%m-%d %H:%M UTC')}",
    ]
    if "baseline" not in results:
        return "\n".join(["# Service load: event streams", "", *header, "", *streams_report(results["streams"])])
    base = results["baseline"]
    two = results["two_plans"]
    lines = [
        "# Service load (wrk)",
        "",
        *header,
        "- service: `gcs serve` in its own process, SQLite, 2 planning worker processes, real pipeline, "
        "`demo` missions; wrk on loopback, 2 threads, bounded runs",
        "",
        "## Idle baseline (4 connections)",
        "",
        _HEAD,
        *(_row(k, v) for k, v in base.items()),
        "",
        f"## GET /v1/missions/{{id}} while two plans run (planning jobs: {two['planning_before']} before, "
        f"{two['planning_after']} after)",
        "",
        _HEAD.replace("endpoint", "connections"),
        _row("1 (idle baseline)", results["baseline_1"]),
        *(_row(c, v, results["baseline_1"] if c == "1" else base["GET /v1/missions/{id}"])
          for c, v in two["by_connections"].items()),
        "",
        "wrk's latency columns are its coordinated-omission-corrected figures at its own back-to-back rate "
        "(thousands of requests a second): every pause of the machine is counted once per request wrk would "
        "have sent during it. The polling client below is the target's client.",
        "",
        *_probes_report(two),
        *_burst_report(results["burst"], base),
        *streams_report(results["streams"]),
    ]
    return "\n".join(lines)


def _probes_report(two: dict[str, Any]) -> list[str]:
    """The polling client's latencies while two plans run, the machine's stalls, and the target's verdict."""
    probes = two["probes"]
    target = probes["status"]["p99_ms"]
    server_ok = two["server_side"]["within_ms"].get("50", 0) >= 0.99
    return [
        f"### One client polling at {PROBE_HZ:g} Hz ({probes['status']['requests']} requests, latency from the "
        "intended send time; `bench/latency_probe.py`)",
        "",
        "| endpoint | p50 ms | p90 ms | p99 ms | max ms | p99 send-to-reply ms | 5xx |",
        "|---|---|---|---|---|---|---|",
        *(f"| {label} | {r['p50_ms']} | {r['p90_ms']} | {r['p99_ms']} | {r['max_ms']} | {r['response']['p99_ms']} "
          f"| {r['server_errors']} |"
          for label, r in (("GET /v1/missions/{id}", probes["status"]),
                           ("unknown route (framework only, JSON 404)", probes["baseline"]))),
        "",
        f"Machine, same seconds: {probes['stalls']['over_20ms']} wake-ups of a sleeping process more than 20 ms "
        f"late and {probes['stalls']['over_50ms']} more than 50 ms late (max {probes['stalls']['max_ms']} ms), "
        f"out of {probes['stalls']['wakeups']}.",
        "",
        f"Target p99 < 50 ms of GET /v1/missions/{{id}} while two plans run: **{target:.1f} ms, "
        f"{'met' if target < 50 else 'NOT met'}** (framework-only route in the same seconds: "
        f"{probes['baseline']['p99_ms']} ms).",
        "",
        f"Server-side (the service's own `gcs_http_request_duration_seconds` over the same "
        f"{two['server_side']['requests']} requests, i.e. without wrk's own scheduling on the shared cores): "
        + ", ".join(f"{v * 100:.1f} % within {k} ms" for k, v in two["server_side"]["within_ms"].items()
                    if float(k) in (5, 10, 25, 50, 100))
        + f" — p99 under 50 ms server-side: **{'yes' if server_ok else 'no'}**.",
        "",
    ]


def _burst_report(burst: dict[str, Any], base: dict[str, Any]) -> list[str]:
    return [
        f"## {burst['missions']} missions posted at once",
        "",
        f"- finished: {burst['done']} / {burst['missions']} done (states seen: {', '.join(burst['states'])})",
        f"- wall time until the last one finished: {burst['wall_s']} s; throughput "
        f"{burst['missions_per_min']} missions/min with 2 workers",
        f"- POST latency (202): p50 {burst['accept_ms_p50']} ms, max {burst['accept_ms_max']} ms",
        "",
        "Read endpoints while the missions were queued and planning (4 connections):",
        "",
        _HEAD,
        *(_row(k, v, base[k]) for k, v in burst["reads_under_load"].items()),
        "",
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true", help="6 missions, 3 s per wrk run")
    parser.add_argument("--only", choices=["streams"], help="run one phase alone (no wrk needed)")
    parser.add_argument("--service-root", type=Path, default=ROOT, help="the checkout to serve (default: this one)")
    parser.add_argument("--out", type=Path, default=OUT, help="report folder (default docs/bench)")
    parser.add_argument("--hold-streams", type=int, help=argparse.SUPPRESS)  # phase 4's client process
    parser.add_argument("--seconds", type=float, default=20.0, help=argparse.SUPPRESS)
    parser.add_argument("--base", help=argparse.SUPPRESS)
    parser.add_argument("ids", nargs="*", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.hold_streams:
        print(json.dumps(asyncio.run(_hold(args.base, args.ids, args.hold_streams, args.seconds))), flush=True)
        return 0
    command = "python -m bench.service_load" + (" --quick" if args.quick else "") + \
        (f" --only {args.only}" if args.only else "") + \
        (f" --service-root {args.service_root}" if args.service_root != ROOT else "")
    results = run(args.quick, args.only, args.service_root.resolve())
    args.out.mkdir(parents=True, exist_ok=True)
    stem = "service_load" + (f"_{args.only}" if args.only else "") + ("_quick" if args.quick else "")
    text = report(results, args.quick, command)
    (args.out / f"{stem}.md").write_text(text)
    (args.out / f"{stem}.json").write_text(json.dumps({"command": command, "machine": machine(), **results}, indent=2))
    print(text)
    if "burst" not in results:
        return 0 if results["streams"]["ready"].get("ready") == STREAMS else 1
    return 0 if results["burst"]["done"] == results["burst"]["missions"] else 1


if __name__ == "__main__":
    sys.exit(main())
