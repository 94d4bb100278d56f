"""A real Ray cluster on this machine for tests and benchmarks: ``ray start --head`` plus worker nodes.

Each node is one ``ray start --block`` in a session of its own; :meth:`LocalRayCluster.stop` kills every
process of those sessions (and any whose command line names this cluster's temporary folder), by id,
so that other people's Ray processes on the machine are never touched. The head's port is picked free.

Ray starts clusters with token authentication. The clusters of one process share one token, made here and
set in this process's environment (the driver's) at the first start and left there: Ray's driver keeps the
first token it loads for the life of the process, so a later local ``ray.init`` must start its cluster with
the same token. No token on the machine is needed or used.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil

RAY_BIN = str(Path(sys.executable).with_name("ray"))
TOKEN_ENV = "RAY_AUTH_TOKEN"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def alive(proc: psutil.Process) -> bool:
    try:
        return proc.status() != psutil.STATUS_ZOMBIE
    except psutil.Error:
        return False


class LocalRayCluster:
    """A head node and ``len(worker_cpus)`` worker nodes, each with its own CPUs and a ``node<i>`` resource."""

    def __init__(self, head_cpus: int = 1, worker_cpus: tuple[int, ...] = (1,), object_store_mb: int = 100) -> None:
        self.head_cpus = head_cpus
        self.worker_cpus = worker_cpus
        self.object_store_bytes = object_store_mb * 2**20
        # Short: Ray's Unix socket paths live under it and must stay under 108 characters.
        self.temp_dir = Path(tempfile.mkdtemp(prefix="rvray", dir="/tmp"))
        self.port = free_port()
        self.address = f"127.0.0.1:{self.port}"
        self.procs: list[subprocess.Popen] = []
        self.token = os.environ.setdefault(TOKEN_ENV, secrets.token_hex(32))

    def _env(self) -> dict[str, str]:
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[2])
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
        env["RAY_USAGE_STATS_ENABLED"] = "0"
        env.setdefault("OMP_NUM_THREADS", "1")
        env[TOKEN_ENV] = self.token
        return env

    def _start_node(self, args: list[str], index: int) -> None:
        cmd = [
            RAY_BIN,
            "start",
            "--block",
            f"--num-cpus={self.head_cpus if index == 0 else self.worker_cpus[index - 1]}",
            f'--resources={{"node{index}": 1}}',
            f"--object-store-memory={self.object_store_bytes}",
            "--disable-usage-stats",
            *args,
        ]
        log = open(self.temp_dir / f"node{index}.log", "wb")  # noqa: SIM115 - kept open for the process
        self.procs.append(
            subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=self._env(), start_new_session=True)
        )

    def start(self, timeout_s: float = 90.0) -> LocalRayCluster:
        head = [
            "--head",
            f"--port={self.port}",
            "--node-ip-address=127.0.0.1",
            f"--temp-dir={self.temp_dir}",
            "--include-dashboard=false",
        ]
        self._start_node(head, 0)
        self._wait(lambda: self._port_open(), timeout_s, "the head node")
        for i in range(len(self.worker_cpus)):
            self._start_node([f"--address={self.address}", "--node-ip-address=127.0.0.1"], i + 1)
        return self

    def wait_for_nodes(self, ray: object, timeout_s: float = 90.0) -> None:
        """Wait (connected as a driver) until every node has joined."""
        want = 1 + len(self.worker_cpus)
        self._wait(lambda: sum(n["Alive"] for n in ray.nodes()) >= want, timeout_s, f"{want} nodes")  # type: ignore[attr-defined]

    def _port_open(self) -> bool:
        with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", self.port), timeout=0.5):
            return True
        return False

    def _wait(self, ok: object, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if ok():  # type: ignore[operator]
                return
            dead = [p for p in self.procs if p.poll() is not None]
            if dead:
                raise RuntimeError(f"a ray node exited while waiting for {what}: see {self.temp_dir}/node*.log")
            time.sleep(0.3)
        raise TimeoutError(f"timed out waiting for {what} (see {self.temp_dir}/node*.log)")

    def processes(self) -> list[psutil.Process]:
        """Every live process of this cluster: the node sessions, and anything naming its temp folder."""
        sessions = {p.pid for p in self.procs}
        mine = str(self.temp_dir)
        out = []
        for proc in psutil.process_iter(["pid", "cmdline"]):
            try:
                if os.getsid(proc.pid) in sessions or any(mine in a for a in (proc.info["cmdline"] or [])):
                    out.append(proc)
            except (psutil.Error, ProcessLookupError, PermissionError):
                continue
        return out

    def stop(self) -> None:
        """SIGKILL every process of the cluster (a test cluster keeps nothing worth a clean shutdown)."""
        for _ in range(5):
            live = [p for p in self.processes() if alive(p)]
            if not live:
                break
            for proc in live:
                with contextlib.suppress(psutil.Error):
                    proc.kill()
            psutil.wait_procs(live, timeout=5)
        for p in self.procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=5)
        shutil.rmtree(self.temp_dir, ignore_errors=True)

    def __enter__(self) -> LocalRayCluster:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
