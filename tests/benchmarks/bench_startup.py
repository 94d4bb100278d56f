"""Start-up time of the ``revind`` command beside a bare interpreter, in one run.

Each command is started as a fresh process (``python -m revind.cli ...``, so the working tree's code is
what runs), the commands taking turns so that machine load falls on all of them alike; the figure is the
median wall time over the repeats, and the ratio is against ``python -c pass`` measured the same way.
The target: ``revind --help``, ``revind info --help`` and ``revind plan --help`` start in <= 0.5 s.
A second table says which heavy libraries each command imports (one extra untimed run each).

    python tests/benchmarks/bench_startup.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
TARGET_S = 0.5
HEAVY = ("torch", "rerun", "scipy", "cv2", "pyarrow", "h5py", "fastapi", "datatools.synth.world")
COMMANDS: dict[str, list[str]] = {
    "python -c pass": ["-c", "pass"],
    "revind --help": ["-m", "revind", "--help"],
    "revind info --help": ["-m", "revind", "info", "--help"],
    "revind plan --help": ["-m", "revind", "plan", "--help"],
    "import revind.cli": ["-c", "import revind.cli"],
}
RUN_CLI = """
import runpy, sys
sys.argv = ["revind", *{argv!r}]
try:
    runpy.run_module("revind.cli", run_name="__main__")
except SystemExit:
    pass
"""
REPORT = """
import sys
print(" ".join(m for m in {heavy!r} if m in sys.modules) or "none", file=sys.stderr)
"""


def environment() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    return env


def run_once(args: list[str], env: dict[str, str]) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, *args], cwd=ROOT, env=env, stdout=subprocess.DEVNULL, check=True)
    return time.perf_counter() - t0


def heavy_imports(args: list[str], env: dict[str, str]) -> str:
    body = RUN_CLI.format(argv=args[2:]) if args[0] == "-m" else args[1]
    code = body + REPORT.format(heavy=HEAVY)
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    return done.stderr.strip().splitlines()[-1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    env = environment()
    times: dict[str, list[float]] = {name: [] for name in COMMANDS}
    load_before = os.getloadavg()
    for argv in COMMANDS.values():  # one warm-up each: the page cache, .pyc files
        run_once(argv, env)
    for _ in range(args.repeat):
        for name, argv in COMMANDS.items():
            times[name].append(run_once(argv, env))
    load_after = os.getloadavg()
    base = statistics.median(times["python -c pass"])
    print(f"median of {args.repeat} runs each; load average {load_before[0]:.2f} before, {load_after[0]:.2f} after")
    print(f"{'command':24s} {'median s':>9s} {'min s':>7s} {'x bare':>7s}  target")
    for name, values in times.items():
        med = statistics.median(values)
        target = "" if not name.startswith("revind") else ("ok" if med <= TARGET_S else f"> {TARGET_S} s")
        print(f"{name:24s} {med:9.3f} {min(values):7.3f} {med / base:7.1f}  {target}")
    print("\nheavy libraries imported (of " + ", ".join(HEAVY) + "):")
    for name, argv in COMMANDS.items():
        print(f"  {name:24s} {heavy_imports(argv, env)}")


if __name__ == "__main__":
    main()
