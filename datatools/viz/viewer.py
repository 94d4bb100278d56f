"""Open a finished recording in a rerun viewer (native, or a web viewer with its gRPC server), and stop it."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
from pathlib import Path


def view_recording(
    path: str | Path, *, serve: bool = False, port: int = 9876, web_port: int = 9090, bind: str = "127.0.0.1"
) -> subprocess.Popen:
    """Open a finished recording: a native viewer (``spawn``) or a web viewer + gRPC server (``serve``).

    Runs the ``rerun`` command of the installed SDK as a child process and returns it; with ``serve`` the
    recording is at :func:`web_viewer_url` until the process ends (bound to ``bind``: this machine only by
    default).
    """
    cmd = [sys.executable, "-m", "rerun", str(path)]
    if serve:
        cmd += ["--serve-web", "--bind", bind, "--port", str(port), "--web-viewer-port", str(web_port)]
    # Its own process group: `python -m rerun` runs the viewer binary as a child, and stop_viewer must
    # reach both (terminating only the wrapper leaves the server running).
    return subprocess.Popen(cmd, start_new_session=True)


def stop_viewer(proc: subprocess.Popen, timeout: float = 10.0) -> None:
    """Stop a viewer started by :func:`view_recording` and every process it started."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)  # children that outlived the wrapper


def web_viewer_url(
    port: int = 9876, web_port: int = 9090, host: str = "127.0.0.1", *, renderer: str | None = "webgl"
) -> str:
    """The address of a recording served by :func:`view_recording` (``serve=True``).

    ``renderer`` picks the viewer's graphics backend: ``webgl`` (default) runs everywhere, in software
    where there is no GPU; the viewer's own default, WebGPU (``None`` or ``"webgpu"``), can crash on a
    software adapter.
    """
    url = f"http://{host}:{web_port}/?url=rerun%2Bhttp%3A%2F%2F{host}%3A{port}%2Fproxy"
    return url if renderer is None else f"{url}&renderer={renderer}"
