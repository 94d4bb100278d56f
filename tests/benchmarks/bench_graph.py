"""Benchmark of the graph, search and planning service, printed in one run.

1. Graph build (features once per node, batched heads on KD-tree candidate pairs, edges, costs, pruning) for
   2,000 and 10,000 nodes, against a per-pair V loop (the same heads called once per candidate pair;
   timed on a sample of pairs and extrapolated to all of them). Targets: <= 15 s and <= 3 min.
2. Plan queries on the 10k-node graph, p50/p99 in-process (target p99 <= 10 ms), against
   networkx.dijkstra_path and scipy.sparse.csgraph.dijkstra (+ path) on the same graph.
3. HTTP load from a loopback client on the 2k-node graph (server: one uvicorn worker in its own process,
   torch threads 1; client concurrency 4): GPS-only plans (target >= 300 req/s, p99 <= 20 ms) and
   image-bearing plans (target >= 30 req/s).

The model: with ``--run RUN_DIR`` a trained run (planner.iql.run.load_run); otherwise a double with the
paper's architecture and real compute (Impala encoder 16/32/32 on 48x64 -> 50, heads 256x256 on
features + goal), untrained weights, whose step estimate is a geometric distance plus 1e-3 x its distance
head's output, so the edge counts are those of a sensible distance head. Node sets are synthetic
traversals (random smooth drives, a node every 3 m): no recorded dataset here is that large.

    python tests/benchmarks/bench_graph.py [--sizes 2000 10000] [--requests 3000] [--run RUN_DIR]
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import contextlib
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from datatools.geo import en_to_latlon  # noqa: E402
from planner.geometry import value_from_steps  # noqa: E402
from planner.graph.build import NodeSet, build_graph, evaluate_pairs  # noqa: E402
from planner.graph.config import GraphConfig  # noqa: E402

ORIGIN = (37.8715, -122.2590)
REWARDS = ["grass", "sunny"]
K_MIN = {"grass": 0.25, "sunny": 0.25}


# ------------------------------------------------------------------------------------------ the model


class _Residual(nn.Module):
    def __init__(self, c: int) -> None:
        super().__init__()
        self.a = nn.Conv2d(c, c, 3, padding=1)
        self.b = nn.Conv2d(c, c, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.b(torch.relu(self.a(torch.relu(x))))


class _Impala(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        cin = 3
        for c in (16, 32, 32):
            layers += [nn.Conv2d(cin, c, 3, padding=1), nn.MaxPool2d(3, 2, padding=1), _Residual(c), _Residual(c)]
            cin = c
        self.body = nn.Sequential(*layers)
        self.out = nn.Sequential(nn.Flatten(), nn.Linear(32 * 6 * 8, 50), nn.LayerNorm(50), nn.Tanh())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(torch.relu(self.body(x)))


def _mlp(out: int) -> nn.Module:
    return nn.Sequential(nn.Linear(53, 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, out))


class ArchitectureDouble:
    """The run API with the paper's network sizes and real compute (see the module docstring)."""

    reward_names = REWARDS
    gamma = 0.99
    fingerprint = "architecture-double"
    dataset_fingerprint = "synthetic"
    max_training_rho = 14.0
    image_size = (64, 48)

    def __init__(self, seed: int = 0) -> None:
        torch.manual_seed(seed)
        self.encoder = _Impala().eval()
        self.heads = {name: _mlp(1).eval() for name in [*REWARDS, "distance"]}
        self.actor = _mlp(10).eval()

    def preprocess(self, jpegs):
        out = []
        for b in jpegs:
            img = cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_REDUCED_COLOR_8)
            if img is None:
                raise ValueError("not a JPEG")
            out.append(self.preprocess_bgr([img])[0])
        return np.stack(out)

    def preprocess_bgr(self, images):
        return np.stack(
            [
                cv2.cvtColor(cv2.resize(i, self.image_size, interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2RGB)
                for i in images
            ]
        )

    @torch.no_grad()
    def encode(self, frames: np.ndarray) -> np.ndarray:
        out = []
        for a in range(0, len(frames), 256):
            x = torch.from_numpy(np.ascontiguousarray(frames[a : a + 256])).permute(0, 3, 1, 2).float() / 255.0
            out.append(self.encoder(x).numpy())
        return np.concatenate(out)

    @torch.no_grad()
    def _head(self, name: str, features: np.ndarray, goals: np.ndarray) -> np.ndarray:
        x = torch.from_numpy(np.concatenate([features, goals], axis=1).astype(np.float32))
        return self.heads[name](x)[:, 0].numpy().astype(np.float64)

    def steps(self, features, goals):
        geometric = goals[:, 2] / 0.3 + 4.0 * (1.0 - goals[:, 1])
        return geometric + 1e-3 * np.tanh(self._head("distance", features, goals))

    def distance_value(self, features, goals):
        return value_from_steps(self.steps(features, goals), self.gamma)

    def value(self, features, goals, reward):
        # one head call per reward, like a trained run (the discount shape comes from the geometry)
        k = 1.0 - 0.75 / (1.0 + np.exp(-self._head(reward, features, goals)))
        geometric = goals[:, 2] / 0.3 + 4.0 * (1.0 - goals[:, 1])
        return value_from_steps(geometric, self.gamma) * k

    @torch.no_grad()
    def policy(self, features, goals, reward=None):
        x = torch.from_numpy(np.concatenate([features, goals], axis=1).astype(np.float32))
        return self.actor(x).numpy()


def load_model(run_dir: str | None):
    if run_dir is None:
        return ArchitectureDouble()
    from planner.iql.run import load_run

    return load_run(run_dir)


# -------------------------------------------------------------------------------------- node sets


def synthetic_nodes(n: int, seed: int = 0, spacing: float = 3.0) -> NodeSet:
    """Random smooth drives with a node every ``spacing`` m, one node per ~36 m² on average."""
    rng = np.random.default_rng(seed)
    side = math.sqrt(n * 36.0)
    east, north, heading, traj, temporal, frames = [], [], [], [], [], []
    count = t = 0
    while count < n:
        length = min(n - count, int(rng.integers(30, 200)))
        x, y = rng.uniform(0, side, 2)
        th = rng.uniform(-math.pi, math.pi)
        for k in range(length):
            if k:
                th += rng.normal(0, 0.25)
                x = float(np.clip(x + spacing * math.cos(th), 0, side))
                y = float(np.clip(y + spacing * math.sin(th), 0, side))
                temporal.append((count + k - 1, count + k))
                frames.append(((count + k - 1) * 10, (count + k) * 10))
            east.append(x)
            north.append(y)
            heading.append(th)
            traj.append(f"drive-{t:05d}")
        count += length
        t += 1
    e, nn_ = np.asarray(east), np.asarray(north)
    lat, lon = en_to_latlon(e, nn_, ORIGIN)
    return NodeSet(
        row=np.arange(n, dtype=np.int64) * 10,
        traj_id=traj,
        step=np.zeros(n, np.int32),
        timestamp=np.zeros(n),
        lat=lat,
        lon=lon,
        east=e,
        north=nn_,
        heading=np.asarray(heading),
        heading_source=["dataset"] * n,
        temporal=np.asarray(temporal, np.int64).reshape(-1, 2),
        temporal_frames=frames,
    )


def synthetic_frames(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, (n, 48, 64, 3), dtype=np.uint8)


# ------------------------------------------------------------------------------------------ 1. build


def bench_build(model, n: int, out_dir: Path) -> tuple[float, float, dict]:
    from planner.graph.storage import RunLink, write_graph

    nodes = synthetic_nodes(n, seed=n)
    t0 = time.perf_counter()
    features = model.encode(synthetic_frames(n, seed=n))
    result = build_graph(nodes, features, model, REWARDS, K_MIN, GraphConfig(), None, progress=False)
    ours = time.perf_counter() - t0
    write_graph(result, out_dir, origin=ORIGIN, run=RunLink(fingerprint=model.fingerprint))

    # Baseline: the same work one pair per call (features still computed once per node): the distance head
    # on every candidate pair, the value heads on the pairs that become edges.
    from planner.graph.build import candidate_pairs

    pairs = candidate_pairs(nodes.east, nodes.north, GraphConfig().candidate_radius(model.max_training_rho))
    sample = pairs[np.random.default_rng(1).choice(len(pairs), size=min(300, len(pairs)), replace=False)]
    t1 = time.perf_counter()
    for i, j in sample:
        evaluate_pairs(model, features, nodes, np.array([[i, j]]), None, 1)
    per_pair_steps = (time.perf_counter() - t1) / len(sample)
    t1 = time.perf_counter()
    for i, j in sample:
        evaluate_pairs(model, features, nodes, np.array([[i, j]]), REWARDS, 1, steps=np.ones(1))
    per_pair_values = (time.perf_counter() - t1) / len(sample)
    t2 = time.perf_counter()
    _ = model.encode(synthetic_frames(n, seed=n))
    encode_s = time.perf_counter() - t2
    edges = result.stats["learned_edges"] + result.stats["temporal_edges"]
    baseline = encode_s + per_pair_steps * len(pairs) + per_pair_values * edges
    return ours, baseline, result.stats


# ---------------------------------------------------------------------------------------- 2. queries


def percentiles(ms: list[float]) -> tuple[float, float]:
    a = np.asarray(ms)
    return float(np.percentile(a, 50)), float(np.percentile(a, 99))


def bench_queries(graph_dir: Path, queries: int, nx_queries: int) -> dict[str, tuple[float, float]]:
    import networkx as nx
    from scipy.sparse.csgraph import dijkstra

    from planner.graph.search import Planner
    from planner.graph.storage import load_graph

    g = load_graph(graph_dir)
    planner = Planner(g)
    rng = np.random.default_rng(7)
    pairs = rng.integers(0, g.num_nodes, (queries, 2))
    csr = g.graphs["grass"].csr
    ours, sp_ms, nx_ms = [], [], []
    answered = 0
    for a, b in pairs:
        t0 = time.perf_counter()
        try:
            planner.plan((g.lat[a], g.lon[a]), (g.lat[b], g.lon[b]), reward="grass")
            answered += 1
        except Exception:  # noqa: BLE001 - an unreachable pair still costs its search
            pass
        ours.append(1e3 * (time.perf_counter() - t0))
    for a, b in pairs:
        t0 = time.perf_counter()
        _, pred = dijkstra(csr, directed=True, indices=int(a), return_predecessors=True)
        node = int(b)
        while node >= 0 and node != a:
            node = int(pred[node])
        sp_ms.append(1e3 * (time.perf_counter() - t0))
    coo = csr.tocoo()
    digraph = nx.DiGraph()
    digraph.add_weighted_edges_from(zip(coo.row.tolist(), coo.col.tolist(), coo.data.tolist(), strict=True))
    for a, b in pairs[:nx_queries]:
        t0 = time.perf_counter()
        with contextlib.suppress(nx.NetworkXNoPath):
            nx.dijkstra_path(digraph, int(a), int(b))
        nx_ms.append(1e3 * (time.perf_counter() - t0))
    print(f"  ({answered}/{queries} random pairs reachable)")
    return {"ours": percentiles(ours), "scipy": percentiles(sp_ms), "networkx": percentiles(nx_ms)}


# ------------------------------------------------------------------------------------------- 3. HTTP


def serve_child(graph_dir: str, port: int) -> None:
    import uvicorn

    from planner.graph.config import ServiceConfig
    from planner.graph.search import Planner
    from planner.graph.service import create_app
    from planner.graph.storage import load_graph

    torch.set_num_threads(1)
    g = load_graph(graph_dir)
    app = create_app({g.name: Planner(g, ArchitectureDouble())}, ServiceConfig(torch_threads=1))
    uvicorn.run(app, host="127.0.0.1", port=port, workers=1, log_level="warning", access_log=False)


def camera_like_jpeg(seed: int = 0) -> bytes:
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.integers(0, 256, (480, 640, 3), dtype=np.uint8), (0, 0), 3)
    img[300:] = (img[300:] * [0.4, 1.0, 0.5]).astype(np.uint8)
    return cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()


async def _post(reader: asyncio.StreamReader, writer: asyncio.StreamWriter, body: bytes) -> tuple[int, bytes]:
    """One POST /plan on a kept-alive HTTP/1.1 connection (a minimal client: its overhead stays out of the way)."""
    head = (
        "POST /plan HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
        f"Content-Length: {len(body)}\r\n\r\n"
    )
    writer.write(head.encode() + body)
    await writer.drain()
    status = int((await reader.readline()).split()[1])
    length = 0
    while True:
        line = await reader.readline()
        if line in (b"\r\n", b""):
            break
        name, _, value = line.decode().partition(":")
        if name.lower() == "content-length":
            length = int(value)
    return status, await reader.readexactly(length)


async def _load(port: int, bodies: list[bytes], concurrency: int) -> tuple[float, list[float], int]:
    latencies: list[float] = []
    failures = 0
    queue = list(range(len(bodies)))
    conns = [await asyncio.open_connection("127.0.0.1", port) for _ in range(concurrency)]
    for b in bodies[:8]:
        await _post(*conns[0], b)  # warm-up

    async def worker(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        nonlocal failures
        while queue:
            i = queue.pop()
            t0 = time.perf_counter()
            status, _ = await _post(reader, writer, bodies[i])
            latencies.append(1e3 * (time.perf_counter() - t0))
            failures += status != 200

    t0 = time.perf_counter()
    await asyncio.gather(*(worker(r, w) for r, w in conns))
    wall = time.perf_counter() - t0
    for _, w in conns:
        w.close()
    return len(bodies) / wall, latencies, failures


def reachable_pairs(graph, count: int, rng: np.random.Generator) -> np.ndarray:
    """Random start/goal node pairs with a route under the grass reward (an unreachable pair is a 422)."""
    from scipy.sparse.csgraph import dijkstra

    csr = graph.graphs["grass"].csr
    out: list[tuple[int, int]] = []
    while len(out) < count:
        starts = rng.integers(0, graph.num_nodes, 16)
        dist = dijkstra(csr, directed=True, indices=starts)
        for row, a in zip(dist, starts, strict=True):
            ok = np.flatnonzero(np.isfinite(row))
            out += [(int(a), int(b)) for b in rng.choice(ok, size=min(len(ok), count // 16 + 1))]
    return np.asarray(out[:count])


def bench_http(graph_dir: Path, requests: int, image_requests: int, concurrency: int = 4) -> dict:
    import httpx

    from planner.graph.service import free_port
    from planner.graph.storage import load_graph

    g = load_graph(graph_dir)
    port = free_port()
    child = subprocess.Popen(
        [sys.executable, __file__, "--serve-child", str(graph_dir), str(port)],
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                if httpx.get(url + "/health", timeout=1).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline or child.poll() is not None:
                raise RuntimeError("server did not start")
            time.sleep(0.2)
        pairs = reachable_pairs(g, max(requests, image_requests), np.random.default_rng(3))

        def body(a: int, b: int, image: str | None = None) -> dict:
            start = {"lat": float(g.lat[a]), "lon": float(g.lon[a])}
            if image is not None:
                start |= {"heading": float(g.heading[a]), "image": image}
            return {
                "graph": g.name,
                "reward": "grass",
                "start": start,
                "goal": {"lat": float(g.lat[b]), "lon": float(g.lon[b])},
            }

        gps = [json.dumps(body(int(a), int(b))).encode() for a, b in pairs[:requests]]
        jpeg = base64.b64encode(camera_like_jpeg()).decode()
        imgs = [json.dumps(body(int(a), int(b), jpeg)).encode() for a, b in pairs[:image_requests]]
        out = {}
        for name, bodies in (("gps", gps), ("image", imgs)):
            rate, lat, failures = asyncio.run(_load(port, bodies, concurrency))
            p50, p99 = percentiles(lat)
            out[name] = {"rate": rate, "p50": p50, "p99": p99, "non200": failures, "n": len(bodies)}
        out["jpeg_bytes"] = len(base64.b64decode(jpeg))
        return out
    finally:
        child.terminate()
        child.wait(30)


# ------------------------------------------------------------------------------------------------ main


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[2000, 10000])
    parser.add_argument("--queries", type=int, default=500)
    parser.add_argument("--nx-queries", type=int, default=60)
    parser.add_argument("--requests", type=int, default=3000)
    parser.add_argument("--image-requests", type=int, default=300)
    parser.add_argument("--threads", type=int, default=2, help="torch threads for the build")
    parser.add_argument("--run", default=None, help="a trained run instead of the architecture double")
    parser.add_argument("--serve-child", nargs=2, metavar=("GRAPH_DIR", "PORT"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.serve_child:
        serve_child(args.serve_child[0], int(args.serve_child[1]))
        return
    torch.set_num_threads(args.threads)
    model = load_model(args.run)
    print(f"model: {type(model).__name__}; torch threads {args.threads}; cpu cores {os.cpu_count()}")
    targets = {2000: 15.0, 10000: 180.0}
    dirs: dict[int, Path] = {}
    with tempfile.TemporaryDirectory(prefix="bench-graph-") as tmp:
        print("\n1. graph build (features + heads on candidate pairs + edges + pruning)")
        for n in args.sizes:
            dirs[n] = Path(tmp) / f"graph-{n}"
            ours, baseline, stats = bench_build(model, n, dirs[n])
            g = stats["graphs"]["grass"]
            target = targets.get(n)
            verdict = "" if target is None else f"  target <= {target:.0f} s: {'ok' if ours <= target else 'MISSED'}"
            print(
                f"  {n:>6} nodes: ours {ours:7.2f} s   per-pair V loop {baseline:8.1f} s (extrapolated)   "
                f"ratio {baseline / ours:6.1f}x{verdict}\n"
                f"          {stats['candidate_pairs']} candidate pairs, {stats['learned_edges']} learned + "
                f"{stats['temporal_edges']} temporal edges; grass graph {g['edges_before_pruning']} -> "
                f"{g['edges_after_pruning']} after pruning"
            )
        big = max(args.sizes)
        print(f"\n2. plan queries on the {big}-node graph, in-process, ms (p50 / p99)")
        q = bench_queries(dirs[big], args.queries, args.nx_queries)
        ours_p50, ours_p99 = q["ours"]
        for name, (p50, p99) in q.items():
            ratio = "" if name == "ours" else f"   p50 ratio {p50 / ours_p50:6.2f}x ours"
            print(f"  {name:<9} {p50:7.2f} / {p99:7.2f}{ratio}")
        print(f"  target p99 <= 10 ms: {'ok' if ours_p99 <= 10 else 'MISSED'}")
        small = min(args.sizes)
        print(f"\n3. HTTP on the {small}-node graph: one uvicorn worker, torch threads 1, client concurrency 4")
        h = bench_http(dirs[small], args.requests, args.image_requests)
        gps, img = h["gps"], h["image"]
        print(
            f"  GPS-only  {gps['rate']:7.1f} req/s  p50 {gps['p50']:6.2f} ms  p99 {gps['p99']:6.2f} ms  "
            f"({gps['n']} requests, {gps['non200']} non-200)   targets >= 300 req/s: "
            f"{'ok' if gps['rate'] >= 300 else 'MISSED'} ({gps['rate'] / 300:.2f}x), p99 <= 20 ms: "
            f"{'ok' if gps['p99'] <= 20 else 'MISSED'}"
        )
        print(
            f"  image     {img['rate']:7.1f} req/s  p50 {img['p50']:6.2f} ms  p99 {img['p99']:6.2f} ms  "
            f"({img['n']} requests with a {h['jpeg_bytes'] // 1024} KiB 640x480 JPEG, {img['non200']} non-200)   "
            f"target >= 30 req/s: {'ok' if img['rate'] >= 30 else 'MISSED'} ({img['rate'] / 30:.2f}x)"
        )


if __name__ == "__main__":
    main()
