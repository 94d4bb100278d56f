"""The planning service: a FastAPI app over graphs loaded at start-up, run by uvicorn.

``GET /health``, ``GET /graphs``, ``GET /graphs/{name}``, ``POST /plan``. Graphs come only from the
directories named at start-up; nothing in a request reaches the filesystem. Errors are JSON
``{"detail": ...}``: 404 unknown graph or reward, 413 body over the size limit, 422 malformed or
unanswerable query. Requests are served concurrently: a GPS-only plan (one compiled Dijkstra, about a
millisecond) runs on the event loop, a plan with an image (encoder and heads, which release the GIL) in the
thread pool. uvicorn finishes in-flight requests on SIGINT/SIGTERM before it exits; SIGHUP reloads the
graph directories (:class:`GraphRegistry`: all of them or none, each read whole).
"""

from __future__ import annotations

import base64
import binascii
import contextlib
import functools
import gc
import json
import logging
import signal
import socket
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Annotated, Any

from fastapi import FastAPI, HTTPException, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, ConfigDict, Field
from starlette.concurrency import run_in_threadpool

from datatools.errors import RevindError
from datatools.images import is_jpeg
from datatools.memory import limit_malloc_arenas, release_unused
from datatools.threads import torch_threads
from planner.graph.config import SearchConfig, ServiceConfig
from planner.graph.errors import GraphError, NoRouteError, QueryError
from planner.graph.provenance import load_model_for
from planner.graph.search import Planner
from planner.graph.storage import load_graph

log = logging.getLogger("revind.serve")


# ------------------------------------------------------------------------------------------ schemas

Latitude = Annotated[float, Field(ge=-90.0, le=90.0, allow_inf_nan=False, description="degrees")]
Longitude = Annotated[float, Field(ge=-180.0, le=180.0, allow_inf_nan=False, description="degrees")]


class StartQuery(BaseModel):
    model_config = ConfigDict(extra="forbid")
    lat: Latitude
    lon: Longitude
    heading: Annotated[float | None, Field(allow_inf_nan=False, description="ENU radians, CCW from east")] = None
    image: Annotated[str | None, Field(description="base64 JPEG of the start camera; needs heading")] = None


class GoalQuery(BaseModel):
    model_config = ConfigDict(extra="forbid")
    lat: Latitude
    lon: Longitude


class PlanRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    graph: Annotated[str, Field(max_length=200)]
    reward: Annotated[str | None, Field(max_length=200, description="default: the graph's first reward")] = None
    start: StartQuery
    goal: GoalQuery


class WaypointOut(BaseModel):
    node: int
    lat: float
    lon: float
    east: float
    north: float
    x: float
    y: float


class JoinOut(BaseModel):
    method: str
    node: int
    distance_m: float
    edges: int
    note: str


class PlanResponse(BaseModel):
    graph: str
    reward: str
    node_path: list[int]
    waypoints: list[WaypointOut]
    edge_costs: list[float]
    edge_kinds: list[str]
    total_cost: float
    predicted_utility: float
    edge_cost_mode: str
    start: JoinOut
    goal: JoinOut
    origin: list[float]
    length_m: float


class ErrorOut(BaseModel):
    detail: Any


ERRORS: dict[int | str, dict[str, Any]] = {
    404: {"model": ErrorOut, "description": "unknown graph or reward"},
    413: {"model": ErrorOut, "description": "request body over the size limit"},
    422: {"model": ErrorOut, "description": "malformed or unanswerable query"},
}


# ------------------------------------------------------------------------------------ size limit


class BodySizeLimit:
    """ASGI middleware: 413 for a body over ``limit`` bytes (declared length or counted while streaming)."""

    def __init__(self, app: Any, limit: int) -> None:
        self.app = app
        self.limit = limit

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        for key, value in scope.get("headers", []):
            if key == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = self.limit + 1
                if declared > self.limit:
                    await self._refuse(send)
                    return
        seen = 0

        async def counting_receive() -> dict:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.limit:
                    # FastAPI passes an HTTPException raised while reading the body through as the response.
                    raise HTTPException(413, detail=f"request body over {self.limit} bytes")
            return message

        await self.app(scope, counting_receive, send)

    async def _refuse(self, send: Any) -> None:
        response = JSONResponse({"detail": f"request body over {self.limit} bytes"}, status_code=413)
        await response({"type": "http"}, _no_receive, send)


async def _no_receive() -> dict:
    return {"type": "http.disconnect"}


# ------------------------------------------------------------------------------------------- the app


def load_planners(dirs: Sequence[str | Path], config: ServiceConfig) -> dict[str, Planner]:
    """One planner per graph directory (names must be unique); runs shared between graphs."""
    planners: dict[str, Planner] = {}
    runs: dict[str, Any] = {}
    for d in dirs:
        graph = load_graph(d, features=config.load_runs)
        if graph.name in planners:
            raise GraphError(f"two graphs named {graph.name!r}", path=d, hint="rename one graph directory")
        model = None
        if config.load_runs:
            key = str(graph.meta.run.path)
            if key not in runs:
                try:
                    runs[key] = load_model_for(graph)
                except RevindError as err:
                    log.warning("graph %s: serving GPS-only plans: %s", graph.name, err.one_line())
                    runs[key] = None
            model = runs[key]
        planners[graph.name] = Planner(graph, model, SearchConfig(max_join_m=config.max_join_m))
    return planners


Loader = Callable[[Sequence[str | Path], ServiceConfig], dict[str, Planner]]
"""Graph directories -> planners by name (default :func:`load_planners`)."""


class GraphRegistry:
    """The graphs being served, replaced as a whole by :meth:`reload`.

    A request takes :attr:`planners` once and uses that mapping to the end, so a reload in between never
    mixes two versions of a graph. Nothing watches the disk: a graph directory replaced while serving is
    ignored until an explicit reload (SIGHUP to ``revind serve``), which loads every directory named at
    start-up again and swaps them in only when all of them load.
    """

    def __init__(
        self,
        planners: dict[str, Planner],
        dirs: Sequence[str | Path] = (),
        config: ServiceConfig | None = None,
        loader: Loader | None = None,
    ) -> None:
        self.planners = planners
        self.dirs = list(dirs)
        self.config = config or ServiceConfig()
        self.loader: Loader = loader or load_planners
        self.generation = 0
        self._lock = threading.Lock()

    @classmethod
    def load(cls, dirs: Sequence[str | Path], config: ServiceConfig, loader: Loader | None = None) -> GraphRegistry:
        loader = loader or load_planners
        return cls(loader(dirs, config), dirs, config, loader)

    def reload(self) -> bool:
        """Load the start-up directories again; True when the new graphs replaced the old ones."""
        if not self.dirs:
            return False
        with self._lock:
            try:
                planners = self.loader(self.dirs, self.config)
            except RevindError as err:
                log.warning("reload failed, still serving generation %d: %s", self.generation, err.one_line())
                return False
            self.planners = planners
            self.generation += 1
        del planners
        gc.collect()
        release_unused()  # the graphs replaced, once their last requests are done
        log.info("reloaded %d graph(s): generation %d", len(self.planners), self.generation)
        return True


class RequestCounter:
    """ASGI middleware: how many HTTP requests reached the app and how many of them it answered."""

    def __init__(self, app: Any) -> None:
        self.app = app
        self.accepted = 0
        self.answered = 0

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        self.accepted += 1
        try:
            await self.app(scope, receive, send)
        finally:
            self.answered += 1

    @property
    def unfinished(self) -> int:
        return self.accepted - self.answered


def create_app(planners: dict[str, Planner] | GraphRegistry, config: ServiceConfig | None = None) -> FastAPI:
    """The FastAPI app over ``planners`` (a fixed mapping, or a registry that can be reloaded)."""
    config = config or ServiceConfig()
    registry = planners if isinstance(planners, GraphRegistry) else GraphRegistry(planners, config=config)
    app = FastAPI(
        title="ReViND planning service",
        version="1",
        description="Routes over topological graphs built from value functions (ReViND, Alg. 3).",
    )

    @app.exception_handler(RequestValidationError)
    async def _invalid(_: Request, err: RequestValidationError) -> JSONResponse:
        # The default handler echoes the input back, and a NaN in it cannot be rendered as JSON.
        detail = [
            {"loc": [str(p) for p in e.get("loc", ())], "msg": e.get("msg"), "type": e.get("type")}
            for e in err.errors()
        ]
        return JSONResponse({"detail": detail}, status_code=422)

    @app.exception_handler(QueryError)
    async def _query_error(_: Request, err: QueryError) -> JSONResponse:
        return JSONResponse({"detail": err.one_line()}, status_code=422)

    @app.exception_handler(RevindError)
    async def _revind_error(_: Request, err: RevindError) -> JSONResponse:
        return JSONResponse({"detail": err.one_line()}, status_code=422)

    @app.get("/health")
    def health() -> dict[str, Any]:
        return {"status": "ok", "graphs": len(registry.planners), "generation": registry.generation}

    @app.get("/graphs")
    def graphs() -> list[dict[str, Any]]:
        return [_graph_summary(p) for p in registry.planners.values()]

    @app.get("/graphs/{name}", responses={404: ERRORS[404]})
    def graph(name: str) -> Any:
        planners = registry.planners
        if name not in planners:
            return _not_found(f"no graph named {name!r}")
        return _graph_summary(planners[name])

    @app.post("/plan", response_model=PlanResponse, responses=ERRORS)
    async def plan(request: PlanRequest) -> Any:
        planner = registry.planners.get(request.graph)
        if planner is None:
            return _not_found(f"no graph named {request.graph!r}")
        if request.reward is not None and request.reward not in planner.graph.graphs:
            return _not_found(f"graph {request.graph!r} has no reward {request.reward!r}")
        image = None
        if request.start.image is not None:
            try:
                image = base64.b64decode(request.start.image, validate=True)
            except (binascii.Error, ValueError) as err:
                raise QueryError(f"image is not valid base64 ({err})", field="start.image") from err
            if not is_jpeg(image):
                raise QueryError("image is not a JPEG", field="start.image")
        call = functools.partial(
            planner.plan,
            (request.start.lat, request.start.lon),
            (request.goal.lat, request.goal.lon),
            reward=request.reward,
            heading=request.start.heading,
            image=image,
        )
        started, cpu_started = time.perf_counter(), time.thread_time()
        try:
            # A GPS-only plan is one compiled Dijkstra (about a millisecond): cheaper on the event loop than a
            # thread hop. An image runs the encoder and the heads, which release the GIL: the thread pool.
            result = call() if image is None else await run_in_threadpool(call)
        except NoRouteError as err:
            return JSONResponse({"detail": err.one_line()}, status_code=422)
        # The answer is built from typed fields already; returning a Response skips re-validating it.
        return Response(
            json.dumps(result.to_json()),
            media_type="application/json",
            headers={"Server-Timing": server_timing(time.perf_counter() - started, time.thread_time() - cpu_started)},
        )

    app.add_middleware(BodySizeLimit, limit=config.max_body_bytes)
    app.state.registry = registry
    return app


def server_timing(seconds: float, cpu_seconds: float | None = None) -> str:
    """The ``Server-Timing`` value of a plan: the planner's own wall time in ms (``plan``: no queue or
    transport) and, when given, the CPU time of the thread that ran it (``cpu``: for a plan answered on the
    event loop, the planner's compute without the waits for the GIL or a core)."""
    value = f"plan;dur={1e3 * seconds:.3f}"
    return value if cpu_seconds is None else f"{value}, cpu;dur={1e3 * cpu_seconds:.3f}"


def parse_server_timing(value: str, metric: str = "plan") -> float | None:
    """The duration in ms of ``metric`` in a ``Server-Timing`` header value, or None when it has none."""
    for entry in value.split(","):
        name, *params = (part.strip() for part in entry.split(";"))
        if name == metric:
            for param in params:
                key, _, number = param.partition("=")
                if key.strip() == "dur":
                    return float(number)
    return None


def _graph_summary(planner: Planner) -> dict[str, Any]:
    return {**planner.graph.summary(), "images": planner.model is not None}


def _not_found(detail: str) -> JSONResponse:
    return JSONResponse({"detail": detail}, status_code=404)


# ------------------------------------------------------------------------------------------- running


MALLOC_ARENAS = 2
"""glibc heaps shared by the server's threads (the event loop, the thread pool, reloads)."""


def run_server(
    dirs: Sequence[str | Path],
    *,
    host: str = "127.0.0.1",
    port: int = 8000,
    config: ServiceConfig | None = None,
    loader: Loader | None = None,
    access_log: bool = True,
) -> None:
    """Serve the graphs in ``dirs`` until SIGINT/SIGTERM (in-flight requests finish first).

    SIGHUP reloads the graph directories (see :class:`GraphRegistry`); the load runs in a thread, so
    requests keep being answered from the old graphs meanwhile. The threads share :data:`MALLOC_ARENAS`
    heaps (:func:`~datatools.memory.limit_malloc_arenas`), so memory freed by a reload or a request is
    reused by the next instead of growing the process.
    """
    import uvicorn

    limit_malloc_arenas(MALLOC_ARENAS)
    config = config or ServiceConfig()
    with torch_threads(config.torch_threads):
        registry = GraphRegistry.load(dirs, config, loader)
        counter = RequestCounter(create_app(registry, config))

        class GracefulServer(uvicorn.Server):
            def handle_exit(self, sig: int, frame: Any) -> None:
                super().handle_exit(sig, frame)
                # uvicorn re-raises the captured signal after its graceful shutdown; SIGTERM is the normal way
                # to stop a service, so it ends with exit code 0 instead of death by signal (Ctrl-C: 130).
                captured = getattr(self, "_captured_signals", None)
                if sig == signal.SIGTERM and isinstance(captured, list) and sig in captured:
                    captured.remove(sig)

        def on_hup(_sig: int, _frame: Any) -> None:
            threading.Thread(target=registry.reload, name="revind-reload", daemon=True).start()

        previous = signal.signal(signal.SIGHUP, on_hup)
        server_config = uvicorn.Config(
            counter,
            host=host,
            port=port,
            workers=1,
            log_level="info",
            access_log=access_log,
            timeout_graceful_shutdown=10,
        )
        try:
            GracefulServer(server_config).run()
        finally:
            signal.signal(signal.SIGHUP, previous)
            # One line a supervisor (or the soak benchmark) checks: every request that reached the app was answered.
            print(
                f"revind serve: stopped; {counter.accepted} requests accepted, {counter.answered} answered, "
                f"{counter.unfinished} unfinished",
                flush=True,
            )


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def serve_in_thread(app: Any, host: str = "127.0.0.1", port: int | None = None) -> Iterator[str]:
    """Run ``app`` with uvicorn in a background thread; yields the base URL; stops it gracefully."""
    import uvicorn

    port = port or free_port(host)
    server = uvicorn.Server(uvicorn.Config(app, host=host, port=port, log_level="warning", lifespan="off"))
    thread = threading.Thread(target=server.run, name="revind-serve", daemon=True)
    thread.start()
    deadline = time.monotonic() + 30
    while not server.started:
        if not thread.is_alive() or time.monotonic() > deadline:
            raise RuntimeError("the server did not start")
        time.sleep(0.02)
    try:
        yield f"http://{host}:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=30)
