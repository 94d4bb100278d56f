"""Soak of the planning service: a real server under steady mixed load for minutes, on loopback only.

The server is ``run_server`` (the code behind ``revind serve``) in its own process on 127.0.0.1 over a
10k-node graph (bench_graph's synthetic traversals and its architecture double: the paper's network sizes,
real compute). Eight kept-alive connections send, in a seeded mix, GPS-only plans, plans with a 640x480
start image, and invalid bodies (malformed JSON, out-of-range or NaN coordinates, unknown graph or reward,
non-JPEG image). While it runs the graph directory is replaced on disk (atomic rename) and the server is
told to reload (SIGHUP) a few times. It ends by itself after ``--min-requests`` requests and
``--min-seconds`` (or at ``--max-seconds``), with SIGTERM while all eight connections are busy.

Required, and printed as ok / FAILED: 0 5xx; every valid request 200; every invalid one 4xx; the
planner's compute for a GPS-only plan on the 10k-node graph (the CPU time of the thread that ran it,
from the service's ``Server-Timing`` header) at p99 <= 10 ms, bench_graph's in-process target, held
under the soak's load; server RSS at the end <= RSS after warm-up + 10%; each reload picked up; and on
SIGTERM every request the server accepted was answered (its own count against the answers the clients
received).

Printed beside them, not required: the planner's wall time in the server (the CPU time plus the waits
for the GIL, held by image plans in the thread pool, and for a core, which the client shares), and the
end-to-end GPS-only latency against bench_graph's HTTP target
(p99 <= 20 ms, measured there at concurrency 4 on a 2k-node graph) and against a reference run at
concurrency 4 on this graph first. With eight requests always in flight a closed-loop client waits, by
Little's law, concurrency / throughput on average, so at this concurrency the end-to-end p99 measures
the queue of the two-core machine, not the planner; the script prints that mean beside it.

    nice -n 10 python tests/benchmarks/soak_service.py [--min-requests 10000] [--min-seconds 300]
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from planner.graph.service import parse_server_timing  # noqa: E402
from tests.benchmarks.bench_graph import (  # noqa: E402
    K_MIN,
    ORIGIN,
    REWARDS,
    ArchitectureDouble,
    camera_like_jpeg,
    reachable_pairs,
    synthetic_frames,
    synthetic_nodes,
)

GPS_HTTP_P99_TARGET_MS = 20.0
GPS_PLAN_P99_TARGET_MS = 10.0
RSS_GROWTH_LIMIT = 0.10
CONCURRENCY = 8
MIX = {"gps": 0.75, "image": 0.10, "invalid": 0.15}


# ------------------------------------------------------------------------------------------ the graph


def build_graph_dir(n: int, out: Path) -> object:
    """Build the n-node graph into ``out``; returns the build result (re-written later to replace it)."""
    import torch

    from planner.graph.build import build_graph
    from planner.graph.config import GraphConfig
    from planner.graph.storage import RunLink, write_graph

    torch.set_num_threads(1)
    model = ArchitectureDouble()
    nodes = synthetic_nodes(n, seed=n)
    features = model.encode(synthetic_frames(n, seed=n))
    result = build_graph(nodes, features, model, REWARDS, K_MIN, GraphConfig(), None, progress=False)
    write_graph(result, out, origin=ORIGIN, run=RunLink(fingerprint=model.fingerprint))
    return result


def serve_child(graph_dir: str, port: int) -> None:
    """The server process: run_server with planners over the architecture double (no run directory)."""
    from planner.graph.config import ServiceConfig
    from planner.graph.search import Planner
    from planner.graph.service import run_server
    from planner.graph.storage import load_graph

    model = ArchitectureDouble()

    def loader(dirs, config):
        graphs = [load_graph(d, features=True) for d in dirs]
        return {g.name: Planner(g, model) for g in graphs}

    run_server([graph_dir], port=port, config=ServiceConfig(torch_threads=1), loader=loader, access_log=False)


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS")


# ------------------------------------------------------------------------------------------- requests


def make_bodies(graph, count: int, seed: int) -> list[tuple[str, bytes]]:
    """(kind, body) in a seeded mix; kind is gps | image | invalid."""
    rng = np.random.default_rng(seed)
    pairs = reachable_pairs(graph, count, rng)
    jpeg = base64.b64encode(camera_like_jpeg()).decode()
    kinds = rng.choice(list(MIX), size=count, p=list(MIX.values()))
    out: list[tuple[str, bytes]] = []
    for k, (a, b) in zip(kinds, pairs, strict=True):
        start = {"lat": float(graph.lat[a]), "lon": float(graph.lon[a])}
        goal = {"lat": float(graph.lat[b]), "lon": float(graph.lon[b])}
        body = {"graph": graph.name, "reward": "grass", "start": start, "goal": goal}
        if k == "image":
            start |= {"heading": float(graph.heading[a]), "image": jpeg}
        if k == "invalid":
            out.append((k, invalid_body(body, int(rng.integers(7)))))
        else:
            out.append((str(k), json.dumps(body).encode()))
    return out


def invalid_body(body: dict, which: int) -> bytes:
    b = json.loads(json.dumps(body))
    if which == 0:
        return json.dumps(b).encode()[:-7]  # cut short: malformed JSON
    if which == 1:
        b["start"]["lat"] = 91.0
    elif which == 2:
        b["goal"]["lon"] = math.nan  # json writes the NaN literal, which the schema refuses
    elif which == 3:
        b["graph"] = "elsewhere"
    elif which == 4:
        b["reward"] = "sunnier"
    elif which == 5:
        b["start"] |= {"heading": 0.0, "image": base64.b64encode(b"GIF89a not a jpeg").decode()}
    else:
        b["goal"] = {"lat": "north", "lon": 1}
    return json.dumps(b).encode()


async def _request(reader, writer, method: str, path: str, body: bytes = b"") -> tuple[int, bytes]:
    status, data, _ = await _request_timed(reader, writer, method, path, body)
    return status, data


async def _request_timed(
    reader, writer, method: str, path: str, body: bytes = b""
) -> tuple[int, bytes, tuple[float | None, float | None]]:
    """One request on a kept-alive connection: status, body and the server's plan wall and CPU times (ms, or
    None where it sent none)."""

    head = f"{method} {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
    writer.write(f"{head}Content-Length: {len(body)}\r\n\r\n".encode() + body)
    await writer.drain()
    line = await reader.readline()
    if not line:
        raise ConnectionError("closed")
    status = int(line.split()[1])
    length = 0
    plan_ms = cpu_ms = None
    while True:
        h = await reader.readline()
        if h in (b"\r\n", b""):
            break
        name, _, value = h.decode().partition(":")
        if name.lower() == "content-length":
            length = int(value)
        elif name.lower() == "server-timing":
            plan_ms = parse_server_timing(value)
            cpu_ms = parse_server_timing(value, "cpu")
    return status, await reader.readexactly(length), (plan_ms, cpu_ms)


class Stats:
    def __init__(self) -> None:
        self.latency: dict[str, list[float]] = {k: [] for k in MIX}
        self.plan_ms: dict[str, list[float]] = {k: [] for k in MIX}
        self.cpu_ms: dict[str, list[float]] = {k: [] for k in MIX}
        self.status: dict[str, dict[int, int]] = {k: {} for k in MIX}
        self.answered = 0
        self.lost_after_sigterm = 0

    def add(self, kind: str, status: int, ms: float, timing: tuple[float | None, float | None] = (None, None)) -> None:
        self.latency[kind].append(ms)
        plan_ms, cpu_ms = timing
        if plan_ms is not None:
            self.plan_ms[kind].append(plan_ms)
        if cpu_ms is not None:
            self.cpu_ms[kind].append(cpu_ms)
        self.status[kind][status] = self.status[kind].get(status, 0) + 1
        self.answered += 1


async def soak(port: int, pid: int, bodies, graph_dir: Path, result, args) -> dict:
    from planner.graph.storage import DatasetLink, RunLink, write_graph

    stats = Stats()
    stop = asyncio.Event()
    rss: list[tuple[float, int, float]] = []  # (seconds, answered, MB)
    reloads: list[dict] = []
    conns = [await asyncio.open_connection("127.0.0.1", port) for _ in range(CONCURRENCY)]
    control_calls = 0
    t0 = time.monotonic()
    cursor = 0

    async def client(reader, writer) -> None:
        nonlocal cursor
        while not stop.is_set():
            kind, body = bodies[cursor % len(bodies)]
            cursor += 1
            t = time.perf_counter()
            try:
                status, _, timing = await _request_timed(reader, writer, "POST", "/plan", body)
            except (ConnectionError, asyncio.IncompleteReadError):
                return  # the server closed the connection (shutdown): this request was never answered
            stats.add(kind, status, 1e3 * (time.perf_counter() - t), timing)

    async def control_get(path: str) -> dict:
        # a connection per call: an idle kept-alive one is closed by the server after a few seconds
        nonlocal control_calls
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        try:
            status, data = await _request(reader, writer, "GET", path)
        finally:
            writer.close()
        control_calls += 1
        assert status == 200, (path, status)
        return json.loads(data)

    async def monitor() -> None:
        next_reload = args.min_seconds / (args.reloads + 1)
        last_print = 0.0
        while True:
            await asyncio.sleep(1.0)
            now = time.monotonic() - t0
            rss.append((now, stats.answered, rss_mb(pid)))
            if now - last_print >= 30:
                last_print = now
                print(f"  {now:6.0f} s  {stats.answered:7d} answered  RSS {rss[-1][2]:6.1f} MB", flush=True)
            if len(reloads) < args.reloads and now >= next_reload * (len(reloads) + 1):
                before = (await control_get("/health"))["generation"]
                await asyncio.to_thread(
                    write_graph,
                    result,
                    graph_dir,
                    origin=ORIGIN,
                    run=RunLink(fingerprint="architecture-double"),
                    dataset=DatasetLink(fingerprint=f"replaced-{len(reloads) + 1}"),
                    overwrite=True,
                )
                os.kill(pid, signal.SIGHUP)
                t_hup = time.monotonic()
                while (await control_get("/health"))["generation"] == before and time.monotonic() - t_hup < 60:
                    await asyncio.sleep(0.05)
                gen = (await control_get("/health"))["generation"]
                reloads.append({"at_s": round(now, 1), "picked_up": gen == before + 1, "s": time.monotonic() - t_hup})
            enough = stats.answered >= args.min_requests and now >= args.min_seconds
            if enough or now >= args.max_seconds:
                return

    tasks = [asyncio.create_task(client(r, w)) for r, w in conns]
    await monitor()
    # Graceful shutdown mid-load: every connection has a request in flight or about to be sent.
    os.kill(pid, signal.SIGTERM)
    shutdown_at = stats.answered
    await asyncio.wait(tasks, timeout=60)
    stop.set()
    for _, w in conns:
        w.close()
    return {
        "stats": stats,
        "rss": rss,
        "reloads": reloads,
        "wall_s": time.monotonic() - t0,
        "control_calls": control_calls,
        "answered_after_sigterm": stats.answered - shutdown_at,
    }


async def reference(port: int, bodies: list[bytes], concurrency: int = 4) -> list[float]:
    """Latencies of GPS-only plans at bench_graph's concurrency, on this machine now (the p99 baseline)."""
    conns = [await asyncio.open_connection("127.0.0.1", port) for _ in range(concurrency)]
    for b in bodies[:8]:
        await _request(*conns[0], "POST", "/plan", b)  # warm-up
    queue = list(bodies)
    out: list[float] = []

    async def worker(reader, writer) -> None:
        while queue:
            body = queue.pop()
            t = time.perf_counter()
            status, _ = await _request(reader, writer, "POST", "/plan", body)
            assert status == 200, status
            out.append(1e3 * (time.perf_counter() - t))

    await asyncio.gather(*(worker(r, w) for r, w in conns))
    for _, w in conns:
        w.close()
    return out


def pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q)) if values else math.nan


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--nodes", type=int, default=10_000)
    parser.add_argument("--min-requests", type=int, default=10_000)
    parser.add_argument("--min-seconds", type=float, default=300.0)
    parser.add_argument("--max-seconds", type=float, default=900.0)
    parser.add_argument("--reloads", type=int, default=3)
    parser.add_argument("--warmup-requests", type=int, default=1000, help="RSS baseline: after this many")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--reference-requests", type=int, default=1000, help="GPS-only p99 baseline first")
    parser.add_argument("--serve-child", nargs=2, metavar=("GRAPH_DIR", "PORT"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.serve_child:
        serve_child(args.serve_child[0], int(args.serve_child[1]))
        return

    from planner.graph.service import free_port
    from planner.graph.storage import load_graph

    with tempfile.TemporaryDirectory(prefix="soak-") as tmp:
        graph_dir = Path(tmp) / "soak"
        t = time.perf_counter()
        result = build_graph_dir(args.nodes, graph_dir)
        print(f"built the {args.nodes}-node graph in {time.perf_counter() - t:.0f} s")
        graph = load_graph(graph_dir)
        bodies = make_bodies(graph, 20_000, args.seed)
        port = free_port()
        child = subprocess.Popen(
            [sys.executable, __file__, "--serve-child", str(graph_dir), str(port)],
            env={**os.environ, "OMP_NUM_THREADS": "1"},
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        try:
            before = _wait_for(port, child)
            rss_idle = rss_mb(child.pid)
            print(f"server pid {child.pid} on 127.0.0.1:{port}, RSS idle {rss_idle:.1f} MB", flush=True)
            gps = [b for k, b in bodies if k == "gps"][: args.reference_requests]
            ref = asyncio.run(reference(port, gps))
            before += len(gps) + 8
            print(
                f"reference (bench_graph's HTTP setting: GPS-only, concurrency 4, {len(gps)} requests): "
                f"p50 {pct(ref, 50):.2f} ms, p99 {pct(ref, 99):.2f} ms; soaking",
                flush=True,
            )
            out = asyncio.run(soak(port, child.pid, bodies, graph_dir, result, args))
            out["control_calls"] += before
            out["reference"] = ref
            code = child.wait(60)
        finally:
            if child.poll() is None:
                child.kill()
                child.wait()
        log = child.stdout.read() if child.stdout else ""
    report(out, log, code, rss_idle, args)


def _wait_for(port: int, child: subprocess.Popen) -> int:
    """Wait until /health answers; returns how many requests that took which the app answered (1)."""
    import httpx

    deadline = time.monotonic() + 120
    while True:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/health", timeout=1).status_code == 200:
                return 1
        except httpx.TransportError:
            pass
        if child.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError("server did not start:\n" + (child.stdout.read() if child.stdout else ""))
        time.sleep(0.2)


def report(out: dict, log: str, code: int, rss_idle: float, args: argparse.Namespace) -> None:
    s: Stats = out["stats"]
    wall = out["wall_s"]
    print(
        f"\n{s.answered} requests answered in {wall:.0f} s ({s.answered / wall:.1f} req/s), concurrency {CONCURRENCY}"
    )
    statuses = [st for kind in MIX for st in s.status[kind]]
    five = sum(n for kind in MIX for st, n in s.status[kind].items() if st >= 500)
    valid_fail = sum(n for kind in ("gps", "image") for st, n in s.status[kind].items() if st != 200)
    invalid_ok = sum(n for st, n in s.status["invalid"].items() if not 400 <= st < 500)
    for kind in MIX:
        lat = s.latency[kind]
        plan = s.plan_ms[kind]
        print(
            f"  {kind:<8} {len(lat):6d}  p50 {pct(lat, 50):7.2f} ms  p99 {pct(lat, 99):7.2f} ms  max "
            f"{max(lat, default=math.nan):7.1f} ms  statuses {dict(sorted(s.status[kind].items()))}"
            + (f"  planner's own p50 / p99 {pct(plan, 50):.2f} / {pct(plan, 99):.2f} ms" if plan else "")
        )
    gps_p99 = pct(s.latency["gps"], 99)
    plan_p99 = pct(s.plan_ms["gps"], 99)
    ref_p99 = pct(out["reference"], 99)
    cpu = s.cpu_ms["gps"]
    print(
        f"  GPS-only planner's own p99 {plan_p99:.2f} ms over {len(s.plan_ms['gps'])} plans "
        f"(target {GPS_PLAN_P99_TARGET_MS:.0f} ms, bench_graph's in-process one); its thread's CPU p50 / p99 "
        f"{pct(cpu, 50):.2f} / {pct(cpu, 99):.2f} ms (the rest of the wall time waits for the GIL or a core)"
    )
    print(
        f"  GPS-only end to end p99: soak {gps_p99:.2f} ms, reference (concurrency 4) {ref_p99:.2f} ms on this "
        f"machine now (ratio {gps_p99 / ref_p99:.2f}x); Little's law mean at concurrency {CONCURRENCY}: "
        f"{1e3 * CONCURRENCY * wall / max(s.answered, 1):.1f} ms; bench_graph's HTTP target "
        f"{GPS_HTTP_P99_TARGET_MS:.0f} ms is at concurrency 4 on 2k nodes (not required here)"
    )
    rss = out["rss"]
    warm = next((mb for _, n, mb in rss if n >= args.warmup_requests), rss[0][2])
    end = rss[-1][2]
    peak = max(mb for *_, mb in rss)
    line = next((x for x in log.splitlines() if x.startswith("revind serve: stopped")), "")
    accepted = int(line.split("; ")[1].split()[0]) if line else -1
    received = s.answered + out["control_calls"]
    reloads = out["reloads"]
    checks = {
        "at least the requests and the time asked": s.answered >= args.min_requests and wall >= args.min_seconds,
        "0 5xx": five == 0,
        "0 failed valid requests": valid_fail == 0,
        "every invalid body 4xx": invalid_ok == 0,
        f"GPS-only plan's CPU p99 <= {GPS_PLAN_P99_TARGET_MS:.0f} ms": len(cpu) == len(s.latency["gps"])
        and pct(cpu, 99) <= GPS_PLAN_P99_TARGET_MS,
        "RSS end <= warm + 10%": end <= warm * (1 + RSS_GROWTH_LIMIT),
        f"{len(reloads)} reloads picked up": bool(reloads) and all(r["picked_up"] for r in reloads),
        "SIGTERM: exit 0, every accepted request answered": code == 0
        and accepted == received
        and line.endswith(" 0 unfinished"),
    }
    print(
        f"  RSS MB: idle {rss_idle:.1f}, after {args.warmup_requests} requests {warm:.1f}, peak {peak:.1f}, "
        f"end {end:.1f} ({100 * (end / warm - 1):+.1f}% of warm; limit +{100 * RSS_GROWTH_LIMIT:.0f}%)"
    )
    print(f"  reloads: {[(r['at_s'], r['picked_up'], round(r['s'], 2)) for r in reloads]} (at s, picked up, took s)")
    print(
        f"  shutdown: {line or 'no stop line'}; clients received {received} answers "
        f"({out['answered_after_sigterm']} after SIGTERM); exit code {code}"
    )
    print(f"  statuses seen: {sorted(set(statuses))}")
    for name, ok in checks.items():
        print(f"  {'ok    ' if ok else 'FAILED'} {name}")
    sys.exit(0 if all(checks.values()) else 1)


if __name__ == "__main__":
    main()
