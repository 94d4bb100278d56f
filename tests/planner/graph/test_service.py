"""The planning service against the real server (uvicorn in a thread, loopback, a free port), over HTTP."""

from __future__ import annotations

import base64
import json
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import httpx
import pytest

from datatools.geo import en_to_latlon
from planner.graph.build import build_from_dataset
from planner.graph.config import GraphConfig, ServiceConfig
from planner.graph.search import Planner
from planner.graph.service import create_app, parse_server_timing, serve_in_thread, server_timing
from planner.graph.storage import RunLink, load_graph, write_graph
from tests.planner.graph.conftest import GREY_RGB, ORIGIN, ClosedFormRun, jpeg, two_route_tables, write_dataset

LIMIT = 256 * 1024


def _ll(east: float, north: float) -> dict:
    lat, lon = en_to_latlon(east, north, ORIGIN)
    return {"lat": float(lat), "lon": float(lon)}


@pytest.fixture(scope="module")
def planners(tmp_path_factory) -> dict[str, Planner]:
    root = tmp_path_factory.mktemp("service")
    ds = write_dataset(root / "ds", two_route_tables())
    run = ClosedFormRun()
    out = root / "campus"
    result = build_from_dataset(ds, run, None, GraphConfig())
    write_graph(result, out, origin=ds.origin, run=RunLink(fingerprint=run.fingerprint))
    return {"campus": Planner(load_graph(out), run)}


@pytest.fixture(scope="module")
def server(planners) -> str:
    with serve_in_thread(create_app(planners, ServiceConfig(max_body_bytes=LIMIT))) as url:
        yield url


def _plan_body(**start) -> dict:
    return {"graph": "campus", "start": {**_ll(0.5, 0.0), **start}, "goal": _ll(59.5, 0.0)}


def test_health_and_graphs(server: str) -> None:
    with httpx.Client(base_url=server) as c:
        assert c.get("/health").json() == {"status": "ok", "graphs": 1, "generation": 0}
        graphs = c.get("/graphs").json()
        assert [g["name"] for g in graphs] == ["campus"]
        one = c.get("/graphs/campus").json()
        assert one["rewards"] == ["grass", "distance"] and one["nodes"] > 0 and one["images"] is True
        r = c.get("/graphs/nowhere")
        assert r.status_code == 404 and "nowhere" in r.json()["detail"]


def test_plans_over_http_match_the_in_process_answer(server: str, planners) -> None:
    with httpx.Client(base_url=server) as c:
        r = c.post("/plan", json=_plan_body())
        assert r.status_code == 200, r.text
        body = r.json()
        local = planners["campus"].plan(
            (body["waypoints"][0]["lat"], body["waypoints"][0]["lon"]), (_ll(59.5, 0)["lat"], _ll(59.5, 0)["lon"])
        )
        assert body["node_path"] == local.node_path
        assert body["total_cost"] == pytest.approx(local.total_cost)
        r = c.post("/plan", json={**_plan_body(), "reward": "distance"})
        assert r.status_code == 200 and r.json()["reward"] == "distance"
        image = base64.b64encode(jpeg(GREY_RGB)).decode()
        r = c.post("/plan", json=_plan_body(heading=0.0, image=image))
        assert r.status_code == 200, r.text
        assert r.json()["start"]["method"] == "image" and r.json()["edge_kinds"][0] == "start"


def test_a_plan_reports_the_planners_own_time_in_server_timing(server: str) -> None:
    with httpx.Client(base_url=server) as c:
        r = c.post("/plan", json=_plan_body())
    assert r.status_code == 200
    ms = parse_server_timing(r.headers["server-timing"])
    cpu = parse_server_timing(r.headers["server-timing"], "cpu")
    assert ms is not None and 0.0 < ms < 60_000.0
    assert cpu is not None and cpu >= 0.0


def test_parse_server_timing_reads_the_named_metrics_duration() -> None:
    assert parse_server_timing(server_timing(0.0042)) == pytest.approx(4.2)
    assert parse_server_timing(server_timing(0.0042, 0.003), "cpu") == pytest.approx(3.0)
    assert parse_server_timing(server_timing(0.0042), "cpu") is None
    assert parse_server_timing("db;dur=1.5, plan;desc=x;dur=2.25") == pytest.approx(2.25)
    assert parse_server_timing("db;dur=1.5") is None
    assert parse_server_timing("plan") is None


BAD_REQUESTS = [
    ("malformed json", b'{"graph": "campus", "start": ', 422),
    ("not an object", b"[1, 2, 3]", 422),
    ("unknown graph", json.dumps({**_plan_body(), "graph": "elsewhere"}).encode(), 404),
    ("unknown reward", json.dumps({**_plan_body(), "reward": "sunny"}).encode(), 404),
    ("NaN latitude", json.dumps(_plan_body(lat=float("nan"))).encode(), 422),
    ("infinite longitude", json.dumps(_plan_body(lon=float("inf"))).encode(), 422),
    ("latitude out of range", json.dumps(_plan_body(lat=91.0)).encode(), 422),
    ("longitude out of range", json.dumps(_plan_body(lon=-181.0)).encode(), 422),
    ("far from the graph", json.dumps(_plan_body(lat=0.0, lon=0.0)).encode(), 422),
    ("bad base64", json.dumps(_plan_body(heading=0.0, image="%%% not base64")).encode(), 422),
    (
        "base64 of a non-JPEG",
        json.dumps(_plan_body(heading=0.0, image=base64.b64encode(b"GIF89a").decode())).encode(),
        422,
    ),
    ("image without heading", json.dumps(_plan_body(image=base64.b64encode(jpeg(GREY_RGB)).decode())).encode(), 422),
    ("string coordinates", json.dumps({**_plan_body(), "goal": {"lat": "north", "lon": 1}}).encode(), 422),
    ("unknown field", json.dumps({**_plan_body(), "path": "/etc/passwd"}).encode(), 422),
    ("huge body", b'{"graph": "' + b"x" * (LIMIT + 10) + b'"}', 413),
]


@pytest.mark.parametrize(("name", "payload", "status"), BAD_REQUESTS, ids=[b[0] for b in BAD_REQUESTS])
def test_bad_requests_are_4xx_json_and_the_server_keeps_serving(server: str, name, payload, status) -> None:
    with httpx.Client(base_url=server) as c:
        r = c.post("/plan", content=payload, headers={"content-type": "application/json"})
        assert r.status_code == status, (name, r.text)
        assert "detail" in r.json()
        assert c.get("/health").status_code == 200


def test_a_streamed_body_over_the_limit_is_413(server: str) -> None:
    def chunks():
        for _ in range(LIMIT // 4096 + 4):
            yield b" " * 4096

    with httpx.Client(base_url=server) as c:
        r = c.post("/plan", content=chunks(), headers={"content-type": "application/json"})
        assert r.status_code == 413
        assert c.get("/health").status_code == 200


def test_concurrent_requests(server: str) -> None:
    def one(i: int) -> int:
        with httpx.Client(base_url=server) as c:
            return c.post("/plan", json={**_plan_body(), "reward": ["grass", "distance"][i % 2]}).status_code

    with ThreadPoolExecutor(8) as pool:
        codes = list(pool.map(one, range(40)))
    assert codes == [200] * 40


def test_graceful_shutdown_finishes_the_request_in_flight(planners) -> None:
    entered = threading.Event()

    class SlowPlanner:
        def __init__(self, inner: Planner) -> None:
            self.inner, self.graph, self.model = inner, inner.graph, inner.model

        def plan(self, *args, **kwargs):
            entered.set()
            time.sleep(0.6)
            return self.inner.plan(*args, **kwargs)

    app = create_app({"campus": SlowPlanner(planners["campus"])})
    result: dict = {}
    with serve_in_thread(app) as url:

        def call() -> None:
            result["status"] = httpx.post(url + "/plan", json=_plan_body(), timeout=10).status_code

        t = threading.Thread(target=call)
        t.start()
        assert entered.wait(10), "the request never reached the planner"  # in flight when the server stops
    t.join(10)
    assert result.get("status") == 200
    with pytest.raises(httpx.TransportError):
        httpx.get(url + "/health", timeout=2)


def test_openapi_fuzzing_finds_no_server_error(server: str) -> None:
    import schemathesis
    from hypothesis import HealthCheck, given, settings
    from hypothesis.errors import Unsatisfiable

    schema = schemathesis.openapi.from_url(server + "/openapi.json")
    ops = [op.ok() for op in schema.get_all_operations()]
    assert {op.path for op in ops} == {"/health", "/graphs", "/graphs/{name}", "/plan"}
    errors: list[str] = []
    statuses: set[int] = set()
    for op in ops:
        for mode in schemathesis.GenerationMode:  # valid inputs, and inputs that break the schema

            @settings(max_examples=20, deadline=None, suppress_health_check=list(HealthCheck), database=None)
            @given(case=op.as_strategy(generation_mode=mode))
            def fuzz(case) -> None:
                response = case.call(base_url=server)
                statuses.add(response.status_code)
                if response.status_code >= 500:
                    errors.append(f"{case.method} {case.path} -> {response.status_code}: {response.text[:200]}")

            try:
                fuzz()
            except Unsatisfiable:
                # GET operations take nothing or one string path parameter: there is no invalid input to make
                assert mode == schemathesis.GenerationMode.NEGATIVE and op.method.upper() == "GET"
    assert {200, 404, 422} <= statuses  # the fuzzing reached answers and refusals
    assert not errors, errors[:5]


def test_revind_serve_binds_loopback_and_exits_cleanly_on_sigterm(planners) -> None:
    import signal
    import subprocess
    import sys

    from planner.graph.service import free_port

    port = free_port()
    graph_dir = str(planners["campus"].graph.path)
    proc = subprocess.Popen(
        [sys.executable, "-m", "revind", "serve", graph_dir, "--port", str(port), "--no-run"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        url = f"http://127.0.0.1:{port}"
        deadline = time.monotonic() + 60
        while True:
            try:
                if httpx.get(url + "/health", timeout=1).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            assert proc.poll() is None and time.monotonic() < deadline, "server did not start"
            time.sleep(0.2)
        r = httpx.post(url + "/plan", json=_plan_body())
        assert r.status_code == 200
        # --no-run: an image cannot be joined by V, and the answer says what to do instead
        image = base64.b64encode(jpeg(GREY_RGB)).decode()
        r = httpx.post(url + "/plan", json=_plan_body(heading=0.0, image=image))
        assert r.status_code == 422 and "without an image" in r.json()["detail"]
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 0
        log = proc.stdout.read()
        assert f"http://127.0.0.1:{port}" in log
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


# ------------------------------------------------------------------- replacing a graph while serving


def _build_into(ds, out, spacing: float, overwrite: bool = False) -> int:
    run = ClosedFormRun()
    result = build_from_dataset(ds, run, None, GraphConfig(spacing_m=spacing))
    write_graph(
        result,
        out,
        origin=ds.origin,
        run=RunLink(fingerprint=run.fingerprint),
        overwrite=overwrite,
    )
    return len(result.nodes)


def test_a_directory_renamed_over_while_loading_is_read_whole_or_refused(tmp_path, monkeypatch) -> None:
    from planner.graph import storage
    from planner.graph.errors import GraphError

    ds = write_dataset(tmp_path / "ds", two_route_tables())
    graph_dir = tmp_path / "campus"
    old_nodes = _build_into(ds, graph_dir, 3.0)
    new_nodes = _build_into(ds, tmp_path / "next", 6.0)
    assert old_nodes != new_nodes
    real_read = storage._read_file

    def replace_after_graph_json(remove_old: bool):
        def read(path, dir_fd, name, **kw):
            data = real_read(path, dir_fd, name, **kw)
            if name == storage.GRAPH_FILE and (tmp_path / "next").exists():
                (graph_dir).rename(tmp_path / "old")  # what atomic_dir(replace=True) does, one step at a time
                (tmp_path / "next").rename(graph_dir)
                if remove_old:
                    import shutil

                    shutil.rmtree(tmp_path / "old")
            return data

        return read

    # The old directory still exists: the whole old graph comes back, none of the new one.
    monkeypatch.setattr(storage, "_read_file", replace_after_graph_json(remove_old=False))
    g = load_graph(graph_dir, features=True)
    assert g.num_nodes == old_nodes and g.features.shape[0] == old_nodes
    assert load_graph(graph_dir).num_nodes == new_nodes
    # The old directory is removed mid-load: a clear refusal, never a mix.
    (tmp_path / "campus").rename(tmp_path / "next")
    (tmp_path / "old").rename(graph_dir)
    monkeypatch.setattr(storage, "_read_file", replace_after_graph_json(remove_old=True))
    with pytest.raises(GraphError, match="missing"):
        load_graph(graph_dir, features=True)


def test_a_failed_reload_keeps_serving_the_old_graphs(tmp_path) -> None:
    from planner.graph.service import GraphRegistry

    ds = write_dataset(tmp_path / "ds", two_route_tables())
    graph_dir = tmp_path / "campus"
    nodes = _build_into(ds, graph_dir, 3.0)
    registry = GraphRegistry.load([graph_dir], ServiceConfig(load_runs=False))
    (graph_dir / "edges.parquet").write_bytes(b"PAR1 not really")
    assert registry.reload() is False
    assert registry.generation == 0 and registry.planners["campus"].graph.num_nodes == nodes


def _wait_healthy(url: str, proc) -> None:
    deadline = time.monotonic() + 60
    while True:
        try:
            if httpx.get(url + "/health", timeout=1).status_code == 200:
                return
        except httpx.TransportError:
            pass
        assert proc.poll() is None and time.monotonic() < deadline, "server did not start"
        time.sleep(0.2)


def test_serve_reloads_on_sighup_only_and_stops_under_load_losing_no_accepted_request(tmp_path) -> None:
    """A replaced graph directory is ignored until SIGHUP, then served whole; SIGTERM mid-load answers every
    request the app accepted (the server's own count against the answers the clients received)."""
    import signal
    import subprocess
    import sys

    from planner.graph.service import free_port

    ds = write_dataset(tmp_path / "ds", two_route_tables())
    graph_dir = tmp_path / "campus"
    old_nodes = _build_into(ds, graph_dir, 3.0)
    port = free_port()
    # the server's log goes to a file: a pipe nobody reads until the end fills up with access-log lines
    # on a fast machine and blocks the server
    log_file = (tmp_path / "serve.log").open("w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "revind", "serve", str(graph_dir), "--port", str(port), "--no-run"],
        stdout=log_file,
        stderr=subprocess.STDOUT,
        text=True,
    )
    url = f"http://127.0.0.1:{port}"
    stop = threading.Event()
    answers: list[int] = []  # the status of every /plan answer the clients received
    gets = [0]

    def get(path: str) -> dict:
        r = httpx.get(url + path, timeout=10)
        gets[0] += 1
        return r.json()

    def client() -> None:
        with httpx.Client(base_url=url, timeout=10) as c:
            while not stop.is_set():
                try:
                    r = c.post("/plan", json=_plan_body())
                except httpx.TransportError:  # refused or closed before the app took it
                    if proc.poll() is not None:
                        return
                    continue
                answers.append(r.status_code)

    try:
        _wait_healthy(url, proc)
        gets[0] += 1
        workers = [threading.Thread(target=client) for _ in range(4)]
        for w in workers:
            w.start()
        time.sleep(0.5)
        new_nodes = _build_into(ds, graph_dir, 6.0, overwrite=True)  # atomic rename under the server
        time.sleep(0.5)
        assert get("/graphs/campus")["nodes"] == old_nodes  # ignored until asked
        proc.send_signal(signal.SIGHUP)
        deadline = time.monotonic() + 30
        while get("/health")["generation"] != 1:
            assert time.monotonic() < deadline, "reload did not happen"
            time.sleep(0.1)
        assert get("/graphs/campus")["nodes"] == new_nodes
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)  # mid-load
        assert proc.wait(30) == 0
        stop.set()
        for w in workers:
            w.join(30)
    finally:
        stop.set()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        log_file.close()
    log = (tmp_path / "serve.log").read_text()
    assert len(answers) > 20 and set(answers) == {200}
    line = next(x for x in log.splitlines() if x.startswith("revind serve: stopped"))
    accepted = int(line.split("; ")[1].split()[0])
    assert accepted == len(answers) + gets[0], (line, len(answers), gets[0])
    assert line.endswith(" 0 unfinished"), line
