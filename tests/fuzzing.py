"""Mutation fuzzing of the toolkit's parsers through the ``revind`` command line.

Each parser has a seed input (a real file of its format, written by the libraries the tests use) and a
command that reads it. A case is one seeded mutation of the seed (byte flips, a truncation, a zeroed or
repeated block) fed to that command, in a forked child of a process that imported the CLI once, so a
case costs milliseconds of start-up and every case is bounded by a timeout (a hang is killed and
counted). The verdict of a case:

- a traceback on stderr, a hang, or an exit code other than 0 or 1 is a failure;
- exit 1 must print one ``revind: error:`` line and leave no output behind (no new file under the
  output location, no temporary sibling);
- exit 0 must leave a valid output (``Dataset.check()`` finds nothing);
- where the harness can tell that the input is invalid (the mutated JSON or TOML no longer parses; the
  mutated HDF5 no longer opens or reads; a frames shard was damaged), exit 0 is a failure.

``tests/benchmarks/fuzz_campaign.py`` runs hundreds of cases per parser; ``tests/test_fuzz_slice.py`` a
small fixed slice of them in the default test run.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import sys
import time
import tomllib
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

# -------------------------------------------------------------------------------------------- mutators


def mutate(data: bytes, rng: np.random.Generator) -> tuple[str, bytes]:
    """One seeded mutation of ``data``: (what was done, the mutated bytes)."""
    n = len(data)
    kind = rng.choice(["flip", "flip", "truncate", "zero", "repeat"])
    if n == 0:
        return "empty", b""
    buf = bytearray(data)
    if kind == "flip":
        k = int(rng.integers(1, 9))
        for pos in rng.integers(0, n, k):
            buf[int(pos)] ^= 1 << int(rng.integers(8))
        return f"flip {k} bits", bytes(buf)
    if kind == "truncate":
        cut = int(rng.integers(0, n))
        return f"truncate at {cut}/{n}", bytes(buf[:cut])
    lo = int(rng.integers(0, n))
    hi = min(n, lo + int(rng.integers(1, 65)))
    if kind == "zero":
        buf[lo:hi] = bytes(hi - lo)
        return f"zero {lo}:{hi}", bytes(buf)
    return f"repeat {lo}:{hi}", bytes(buf[:hi] + buf[lo:])


# ------------------------------------------------------------------------------------- running the CLI


@dataclass
class Outcome:
    code: int | None
    """Exit code; None when the run was killed for running past its timeout."""
    stdout: str
    stderr: str
    seconds: float

    @property
    def hang(self) -> bool:
        return self.code is None

    @property
    def traceback(self) -> bool:
        return "Traceback (most recent call last)" in self.stderr


PRELOAD = (
    "revind.cli",
    "datatools.recon",
    "datatools.bags.convert",
    "labelers.manual",
    "labelers.rewards",
    "labelers.specs",
    "labelers.label_studio",
)
"""Imported before forking, so that a case's child starts with the command's modules loaded."""


def preload() -> None:
    import importlib

    for name in PRELOAD:
        importlib.import_module(name)
    from revind.cli import build_parser

    build_parser()  # imports every command's module


def run_cli(argv: list[str], workdir: Path, timeout: float = 60.0) -> Outcome:
    """``revind ARGV`` in a forked child (this process has imported the CLI); killed after ``timeout``."""
    preload()
    from revind.cli import main

    out, err = workdir / "stdout.txt", workdir / "stderr.txt"
    sys.stdout.flush()
    sys.stderr.flush()
    t0 = time.monotonic()
    pid = os.fork()
    if pid == 0:  # the child: never returns
        code = 70
        try:
            fd_out = os.open(out, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
            fd_err = os.open(err, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
            os.dup2(fd_out, 1)
            os.dup2(fd_err, 2)
            os.dup2(os.open(os.devnull, os.O_RDONLY), 0)
            # sys.stdout/stderr may be another object (pytest's capture): point them at the files too
            sys.stdout = open(1, "w", buffering=1, closefd=False)  # noqa: SIM115
            sys.stderr = open(2, "w", buffering=1, closefd=False)  # noqa: SIM115
            try:
                code = int(main(argv) or 0)
            except SystemExit as e:
                code = e.code if isinstance(e.code, int) else 2
            except BaseException:
                traceback.print_exc()
                code = 70
        finally:
            with contextlib.suppress(Exception):
                sys.stdout.flush()
                sys.stderr.flush()
            os._exit(code)
    code: int | None = None
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            code = os.waitstatus_to_exitcode(status)
            break
        if time.monotonic() - t0 > timeout:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            break
        time.sleep(0.005)
    return Outcome(code, out.read_text(errors="replace"), err.read_text(errors="replace"), time.monotonic() - t0)


def tree_listing(root: Path) -> set[str]:
    """Every path under ``root`` (relative), and ``root`` itself if it exists."""
    if not root.exists():
        return set()
    return {"."} | {str(p.relative_to(root)) for p in root.rglob("*")}


def temp_siblings(target: Path) -> list[Path]:
    parent = target.parent
    return [p for p in parent.iterdir() if p.name.startswith(f".{target.name}.tmp-")] if parent.is_dir() else []


# ---------------------------------------------------------------------------------------------- parsers


@dataclass
class Parser:
    """One parser under fuzz: its seed file and how a mutated copy is fed to the CLI."""

    name: str
    seed: Path
    """The file to mutate (inside ``seed_root`` when the input is a folder)."""
    argv: Callable[[Path, Path], list[str]]
    """(mutated input, output) -> CLI arguments."""
    output: Callable[[Path], Path]
    """The case folder -> where the command writes (checked for partial output)."""
    seed_root: Path | None = None
    """A folder input (e.g. a rosbag2 folder): copied whole, ``seed`` mutated inside it."""
    invalid: Callable[[Path], bool] | None = None
    """Whether the mutated file is known to be invalid (exit 0 is then a failure)."""
    valid_output: Callable[[Path], list[str]] | None = None
    """Problems of the output after exit 0 (default: Dataset(output).check())."""
    reset: Callable[[], None] | None = None
    """Undo what a successful run wrote outside the case folder (e.g. a label set in a shared dataset)."""
    expect_failure: bool = False
    """Every mutation is damage the command must refuse (the frames shard under info --check)."""
    names: Callable[[Path], str] | None = None
    """Text stderr must contain on exit 1 (e.g. the damaged shard's path)."""


@dataclass
class Tally:
    inputs: int = 0
    accepted: int = 0
    refused: int = 0
    tracebacks: int = 0
    hangs: int = 0
    partial_outputs: int = 0
    bad_exits: int = 0
    """Exit codes other than 0/1, exit 0 on known-invalid input, or an error that is not one clear line."""
    failures: list[str] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def failed(self) -> int:
        return self.tracebacks + self.hangs + self.partial_outputs + self.bad_exits


def run_case(parser: Parser, data: bytes, what: str, case_dir: Path, tally: Tally, timeout: float) -> None:
    if case_dir.exists():
        shutil.rmtree(case_dir)
    case_dir.mkdir(parents=True)
    if parser.seed_root is not None:
        root = case_dir / parser.seed_root.name
        shutil.copytree(parser.seed_root, root)
        target = root / parser.seed.relative_to(parser.seed_root)
        src = root
    else:
        target = case_dir / parser.seed.name
        src = target
    target.write_bytes(data)
    output = parser.output(case_dir)
    before = tree_listing(output)
    res = run_cli(parser.argv(src, case_dir / "out"), case_dir, timeout)
    tally.inputs += 1
    tally.seconds += res.seconds
    label = f"{parser.name} [{what}]"
    if res.hang:
        tally.hangs += 1
        tally.failures.append(f"{label}: hang (killed after {timeout:.0f} s)")
    elif res.traceback:
        tally.tracebacks += 1
        tail = res.stderr.strip().splitlines()[-1] if res.stderr.strip() else ""
        tally.failures.append(f"{label}: traceback: {tail}")
    elif res.code == 0:
        problems = []
        if parser.expect_failure or (parser.invalid is not None and parser.invalid(target)):
            problems.append("exit 0 on invalid input")
        else:
            check = parser.valid_output or _dataset_problems
            problems += check(output)
        if problems:
            tally.bad_exits += 1
            tally.failures.append(f"{label}: {problems[0]}")
        else:
            tally.accepted += 1
    elif res.code == 1:
        tally.refused += 1
        lines = [x for x in res.stderr.splitlines() if x.strip()]
        errors = [x for x in lines if x.startswith("revind: error:")]
        if len(errors) != 1:
            tally.bad_exits += 1
            tally.failures.append(f"{label}: exit 1 without one error line: {res.stderr[-300:]!r}")
        elif parser.names is not None and parser.names(src) not in res.stderr:
            tally.bad_exits += 1
            tally.failures.append(f"{label}: the error does not name {parser.names(src)}: {errors[0]}")
        after = tree_listing(output)
        leftover = sorted(after - before)[:3] + [str(p) for p in temp_siblings(output)][:3]
        if leftover:
            tally.partial_outputs += 1
            tally.failures.append(f"{label}: exit 1 left {leftover}")
    else:
        tally.bad_exits += 1
        tally.failures.append(f"{label}: exit {res.code}: {res.stderr.strip()[-200:]!r}")
    if parser.reset is not None:
        parser.reset()


def run_parser(parser: Parser, count: int, seed: int, work: Path, timeout: float = 60.0) -> Tally:
    """``count`` seeded mutations of ``parser``'s seed through its command."""
    rng = np.random.default_rng([seed, _stable_hash(parser.name)])
    data = parser.seed.read_bytes()
    tally = Tally()
    for i in range(count):
        what, mutated = mutate(data, rng)
        run_case(parser, mutated, what, work / parser.name / f"{i:04d}", tally, timeout)
        shutil.rmtree(work / parser.name / f"{i:04d}", ignore_errors=True)
    return tally


def _stable_hash(text: str) -> int:
    return int.from_bytes(text.encode()[:8].ljust(8, b"\0"), "little")


def _dataset_problems(path: Path) -> list[str]:
    from datatools.dataset import Dataset

    try:
        return Dataset(path).check()
    except Exception as err:  # noqa: BLE001 - any failure to open the claimed output is a problem
        return [f"output unreadable: {err}"]


# ------------------------------------------------------------------------------- oracles of invalidity


def json_invalid(path: Path) -> bool:
    try:
        json.loads(path.read_bytes())
    except (ValueError, UnicodeDecodeError):
        return True
    return False


def toml_invalid(path: Path) -> bool:
    try:
        tomllib.loads(path.read_bytes().decode())
    except (ValueError, UnicodeDecodeError):
        return True
    return False


def hdf5_invalid(path: Path) -> bool:
    """The file no longer opens, or one of its datasets no longer reads, with h5py."""
    import h5py

    try:
        with h5py.File(path, "r") as h:
            h.visititems(lambda _n, obj: obj[()] if isinstance(obj, h5py.Dataset) else None)
            dict(h.attrs)
    except Exception:  # noqa: BLE001 - h5py raises many kinds on a damaged file
        return True
    return False


# ---------------------------------------------------------------------------------------------- seeds


def build_parsers(root: Path) -> list[Parser]:
    """Seed inputs for every parser under ``root``, and how each is fed to the CLI."""
    from datatools.dataset import Dataset
    from tests.datatools.bags.bagfiles import bag_path, make_drive, write_bag
    from tests.datatools.recon_files import write_recon_file
    from tests.labelers.helpers import grass_pattern_dataset

    root.mkdir(parents=True, exist_ok=True)
    parsers: list[Parser] = []

    # RECON HDF5
    recon = write_recon_file(root / "seed_r01.hdf5", 6)
    parsers.append(
        Parser(
            "recon-hdf5",
            recon,
            lambda src, out: ["convert", "recon", str(src), "-o", str(out), "--workers", "1"],
            lambda case: case / "out",
            invalid=hdf5_invalid,
        )
    )

    # Bags: ROS1, ROS2 (sqlite3 and mcap storage), MCAP (ROS2 and ROS1 profiles)
    drive = make_drive(2.0, image_hz=5.0, odom_hz=20.0, gps_hz=5.0, cmd_hz=5.0)
    for container in ("rosbag1", "rosbag2-sqlite3", "rosbag2-mcap", "mcap-ros2", "mcap-ros1"):
        path = write_bag(drive, bag_path(root / "bags", container), container)
        if path.is_dir():
            inner = next(p for p in sorted(path.iterdir()) if p.suffix in (".db3", ".mcap"))
            for target, tag in ((inner, ""), (path / "metadata.yaml", "-metadata")):
                parsers.append(
                    Parser(
                        f"{container}{tag}",
                        target,
                        lambda src, out: ["convert", "bag", str(src), "-o", str(out), "--workers", "1"],
                        lambda case: case / "out",
                        seed_root=path,
                    )
                )
        else:
            parsers.append(
                Parser(
                    container,
                    path,
                    lambda src, out: ["convert", "bag", str(src), "-o", str(out), "--workers", "1"],
                    lambda case: case / "out",
                )
            )

    # A dataset for the label and reward parsers (written once; each case adds and removes one set)
    ds_path = root / "ds"
    ds, _ = grass_pattern_dataset(ds_path, num_traj=3, steps=20, size=(64, 48))
    _write_label_set(ds, "grass", np.tile(np.r_[np.ones(10), np.zeros(10)], 3).astype(np.float32))

    def reset_set(kind: str) -> Callable[[], None]:
        def reset() -> None:
            Dataset(ds_path).remove_column_set(kind, "fz")
            shutil.rmtree(ds_path / ".staging", ignore_errors=True)

        return reset

    def set_problems(kind: str) -> Callable[[Path], list[str]]:
        def problems(_out: Path) -> list[str]:
            d = Dataset(ds_path)
            if "fz" not in d.column_set_names(kind):
                return [f"exit 0 but no {kind}/fz"]
            return d.check(deep=False)

        return problems

    texts = {
        "manual-intervals.csv": "traj_id,start_step,end_step,value\ntraj00,0,9,1\ntraj00,10,19,0\ntraj01,3,12,1\n",
        "manual-frames.csv": "traj_id,step,value\n" + "".join(f"traj02,{s},{s % 2}\n" for s in range(20)),
        "label-studio.json": json.dumps(_label_studio_tasks(), indent=1),
        "label-studio-min.json": json.dumps(_label_studio_min(), indent=1),
    }
    for name, text in texts.items():
        path = root / name
        path.write_text(text)
        parsers.append(
            Parser(
                name.rsplit(".", 1)[0],
                path,
                lambda src, out: ["label", "manual", str(ds_path), "--name", "fz", "--from", str(src)],
                lambda _case: ds_path / "labels" / "fz",
                invalid=json_invalid if name.endswith(".json") else None,
                valid_output=set_problems("labels"),
                reset=reset_set("labels"),
            )
        )
    spec = root / "reward.toml"
    spec.write_text(
        'expression = "-1 + 0.75 * grass"\ndescription = "prefer grass"\n\n[fill]\ngrass = 0.0\n',
    )
    parsers.append(
        Parser(
            "reward-toml",
            spec,
            lambda src, out: ["reward", str(ds_path), "--name", "fz", "--spec", str(src)],
            lambda _case: ds_path / "rewards" / "fz",
            invalid=toml_invalid,
            valid_output=set_problems("rewards"),
            reset=reset_set("rewards"),
        )
    )

    # dataset.json and a label set's meta.json, read by `revind info --check`; a frames shard likewise
    small = root / "small"
    shutil.copytree(ds_path, small, ignore=shutil.ignore_patterns(".staging"))
    for rel in ("dataset.json", "labels/grass/meta.json"):
        parsers.append(
            Parser(
                rel.replace("/", "-"),
                small / rel,
                lambda src, out: ["info", str(src), "--check"],
                lambda case: case / "small.out",
                seed_root=small,
                invalid=json_invalid,
                valid_output=lambda _out: [],
            )
        )
    shard = sorted((small / "frames").glob("*.parquet"))[0]
    parsers.append(
        Parser(
            "frames-shard",
            shard,
            lambda src, out: ["info", str(src), "--check"],
            lambda case: case / "small.out",
            seed_root=small,
            expect_failure=True,
            names=lambda src: str(src / "frames" / shard.name),
        )
    )
    return parsers


def _write_label_set(ds, name: str, values: np.ndarray) -> None:
    import pyarrow as pa

    w = ds.column_set_writer("labels", name, {"labeler": "fixture"})
    offsets = ds.shard_offsets()
    for i in range(ds.num_shards):
        w.write_shard(i, pa.table({"value": pa.array(values[offsets[i] : offsets[i + 1]], pa.float32())}))
    w.commit({"labeler": "fixture"})


def _label_studio_tasks() -> list[dict]:
    out = []
    for i, (traj, step) in enumerate([("traj00", 0), ("traj00", 5), ("traj01", 2), ("traj02", 19)]):
        out.append(
            {
                "id": i + 1,
                "data": {"traj_id": traj, "step": step, "row": 0, "image": f"/data/{traj}_{step}.jpg"},
                "annotations": [
                    {
                        "id": 10 + i,
                        "was_cancelled": False,
                        "result": [
                            {
                                "from_name": "label",
                                "to_name": "image",
                                "type": "choices",
                                "value": {"choices": ["yes" if i % 2 == 0 else "no"]},
                            }
                        ],
                    }
                ],
            }
        )
    return out


def _label_studio_min() -> list[dict]:
    return [
        {"image": f"{s}.jpg", "traj_id": "traj00", "step": s, "choice": "yes" if s % 3 else "no", "id": s + 1}
        for s in range(0, 20, 2)
    ]
