"""Crash campaign: every stage SIGKILLed at seeded random moments, then checked and re-run.

Stages, each a ``revind`` command on small real inputs: convert recon (RECON-layout HDF5), convert bag
(ROS1 bag), label hsv, export gnm, label classifier, reward, train (its checkpoint writes), graph build.
Each stage first runs uninterrupted (the reference, and its duration T). Then, ``--kills`` times, it starts
from the state before it (a fresh output location; the dataset with its earlier label and reward sets)
and is SIGKILLed at a moment drawn uniformly from [0, T). After each kill:

- intact: the dataset passes ``Dataset.check()``, the earlier label/reward sets are byte-identical, and
  the stage's own output is absent or complete (a dataset that checks, a graph that loads, a run whose
  checkpoint loads);
- resumed-equal: re-running the command (``--resume`` for train) exits 0 with the reference's result (a
  kill that landed after a new dataset's or graph's rename leaves it complete: it is compared as it is):
  same frames fingerprint and frame columns, same label/reward values and set key, same trained
  weights, same graph files.

The command runs in a forked child of a process that imported the CLI once (so the kill lands in the
stage's work, not in interpreter start-up), in its own process group, killed whole. Prints kills,
intact and resumed-equal per stage; exits 1 unless all of them are equal.

    nice -n 10 python tests/benchmarks/crash_campaign.py [--kills 20] [--seed 0] [--only STAGE ...]
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import os
import pickle
import shutil
import signal
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from tests.fuzzing import preload  # noqa: E402

# ---------------------------------------------------------------------------------- forked execution


def _fork(target: Callable[[], Any], out: Path) -> int:
    pid = os.fork()
    if pid == 0:
        code = 70
        try:
            os.setpgid(0, 0)
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, 1)
            os.dup2(os.open(out.with_suffix(".err"), os.O_WRONLY | os.O_CREAT | os.O_TRUNC), 2)
            result = target()
            out.write_bytes(pickle.dumps(result))
            code = 0 if not isinstance(result, int) else result
        except BaseException:
            traceback.print_exc()
        finally:
            os._exit(code)
    with contextlib.suppress(PermissionError, ProcessLookupError):
        os.setpgid(pid, pid)
    return pid


def run_cli(argv: list[str], work: Path, kill_after: float | None = None) -> tuple[int | None, float]:
    """(exit code, or None when killed; seconds) of ``revind ARGV`` in a forked child."""
    from revind.cli import main

    t0 = time.monotonic()
    pid = _fork(lambda: int(main(argv) or 0), work / "cli.out")
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            return os.waitstatus_to_exitcode(status), time.monotonic() - t0
        if kill_after is not None and time.monotonic() - t0 >= kill_after:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
            return None, time.monotonic() - t0
        time.sleep(0.002)


def in_child(fn: Callable[[], Any]) -> Any:
    """``fn()`` computed in a forked child (torch work stays out of this process, which keeps forking)."""
    out = Path(tempfile.gettempdir()) / f"crash-campaign-{os.getpid()}.pkl"
    out.unlink(missing_ok=True)
    pid = _fork(fn, out)
    _, status = os.waitpid(pid, 0)
    if not out.is_file():
        raise RuntimeError(f"child failed: {(out.with_suffix('.err')).read_text()[-2000:]}")
    return pickle.loads(out.read_bytes())


# ------------------------------------------------------------------------------------ what is compared


def tree_digest(root: Path, skip: tuple[str, ...] = ()) -> dict[str, str]:
    """sha256 of every file under ``root`` (relative path -> hex), leaving out names in ``skip``."""
    out = {}
    if root.exists():
        for p in sorted(root.rglob("*")):
            if p.is_file() and p.name not in skip:
                out[str(p.relative_to(root))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def table_digest(table: Any) -> dict[str, str]:
    """Column -> sha256 of its values (floats by their bits, so NaN equals NaN)."""
    out = {}
    for name in table.column_names:
        values = table.column(name).to_numpy(zero_copy_only=False)
        data = values.tobytes() if values.dtype != object else repr(values.tolist()).encode()
        out[name] = hashlib.sha256(data).hexdigest()
    return out


def dataset_result(path: Path) -> Any:
    from datatools.dataset import Dataset

    ds = Dataset(path)
    cols = [c for c in ds.columns() if c != "image"]
    return ds.fingerprint, table_digest(ds.read_columns(cols))


def set_result(path: Path, kind: str, name: str) -> Any:
    from datatools.dataset import Dataset

    ds = Dataset(path)
    meta = ds.column_set(kind, name).meta
    root = ds.column_set_dir(kind, name)
    # classifier.pt holds the training's timings beside the weights: its tensors are compared instead
    files = tree_digest(root, skip=("meta.json", "classifier.pt"))
    weights = weights_digest(root / "classifier.pt") if (root / "classifier.pt").is_file() else None
    return meta["key"], table_digest(ds.read_column_set(kind, name)), files, weights


def weights_digest(path: Path) -> str:
    def digest() -> str:
        import io

        import torch

        blob = torch.load(io.BytesIO(path.read_bytes()), weights_only=True)
        h = hashlib.sha256()
        for k in sorted(blob["state"]):
            h.update(k.encode() + blob["state"][k].numpy().tobytes())
        return h.hexdigest()

    return in_child(digest)


def run_result(run_dir: Path) -> Any:
    def digest() -> Any:
        import torch

        from planner.iql.run import RunDir, load_run

        torch.set_num_threads(1)
        run = load_run(run_dir)
        state = run.model.state_dict()
        h = hashlib.sha256()
        for k in sorted(state):
            h.update(k.encode() + state[k].detach().cpu().numpy().tobytes())
        meta = RunDir(run_dir).meta
        return h.hexdigest(), meta.step, meta.status

    return in_child(digest)


def graph_result(graph_dir: Path) -> Any:
    from planner.graph.storage import load_graph

    load_graph(graph_dir, features=True)
    return tree_digest(graph_dir, skip=("graph.json",))


# ---------------------------------------------------------------------------------------------- stages


@dataclass
class Stage:
    name: str
    argv: Callable[[Path], list[str]]
    """work folder -> the command."""
    prepare: Callable[[Path], None]
    """Put the work folder in the state before the stage."""
    result: Callable[[Path], Any]
    """The stage's result in the work folder (compared with the reference's)."""
    intact: Callable[[Path], list[str]]
    """Problems of the state a kill left (before any re-run)."""
    rerun: Callable[[Path], list[str]] | None = None
    """The re-run command (default: ``argv``)."""
    committed: Callable[[Path], bool] | None = None
    """Whether the output was complete before the kill (its rename done): nothing to re-run, it is compared."""


@dataclass
class Count:
    attempts: int = 0
    kills: int = 0
    intact: int = 0
    resumed_equal: int = 0
    finished_first: int = 0
    committed_first: int = 0
    """Kills that landed after the output's commit (a re-run would refuse the existing output)."""
    reference_s: float = 0.0
    problems: list[str] | None = None


def build_stages(root: Path) -> list[Stage]:
    from datatools.dataset import Dataset
    from tests.datatools.bags.bagfiles import bag_path, make_drive, write_bag
    from tests.datatools.recon_files import write_recon_file

    src = root / "src"
    recon = src / "recon"
    recon.mkdir(parents=True)
    for i in range(3):
        write_recon_file(recon / f"jackal_2019-08-27-18-11-19_{i}_r0{i}.hdf5", 30, seed=i, start_time=1.5e9 + 100 * i)
    drive = make_drive(12.0, image_hz=8.0, jpeg_noise=True, image_size=(320, 240))
    bag = write_bag(drive, bag_path(src / "bags", "rosbag1"), "rosbag1")
    base = root / "base"  # the dataset later stages start from, with the sets each stage needs

    def dataset_intact(ds_path: Path, keep: dict[str, dict[str, str]]) -> list[str]:
        problems = Dataset(ds_path).check()
        for rel, digest in keep.items():
            if tree_digest(ds_path / rel) != digest:
                problems.append(f"{rel} changed")
        return problems

    def output_dataset_intact(out: Path) -> list[str]:
        if not out.exists():
            return []
        return Dataset(out).check()

    stages: list[Stage] = []
    stages.append(
        Stage(
            "convert recon",
            lambda w: ["convert", "recon", str(recon), "-o", str(w / "ds"), "--workers", "1"],
            lambda w: shutil.rmtree(w / "ds", ignore_errors=True),
            lambda w: dataset_result(w / "ds"),
            lambda w: output_dataset_intact(w / "ds"),
            committed=lambda w: (w / "ds").exists(),
        )
    )
    stages.append(
        Stage(
            "convert bag",
            lambda w: ["convert", "bag", str(bag), "-o", str(w / "ds"), "--workers", "1"],
            lambda w: shutil.rmtree(w / "ds", ignore_errors=True),
            lambda w: dataset_result(w / "ds"),
            lambda w: output_dataset_intact(w / "ds"),
            committed=lambda w: (w / "ds").exists(),
        )
    )

    earlier: dict[str, dict[str, dict[str, str]]] = {}

    def set_stage(name: str, kind: str, set_name: str, argv: Callable[[Path], list[str]], before: list[str]) -> Stage:
        def prepare(w: Path) -> None:
            shutil.rmtree(w / "ds", ignore_errors=True)
            shutil.copytree(base, w / "ds", ignore=shutil.ignore_patterns(".staging", ".cache"))
            d = Dataset(w / "ds")
            for k in ("labels", "rewards"):
                for n in d.column_set_names(k):
                    if f"{k}/{n}" not in before:
                        d.remove_column_set(k, n)
            earlier[name] = {rel: tree_digest(w / "ds" / rel) for rel in before}

        return Stage(
            name,
            argv,
            prepare,
            lambda w: set_result(w / "ds", kind, set_name),
            lambda w: dataset_intact(w / "ds", earlier[name]),
        )

    stages.append(
        set_stage(
            "label hsv",
            "labels",
            "grass",
            lambda w: ["label", "hsv", str(w / "ds"), "--preset", "grass", "--name", "grass", "--workers", "1"],
            [],
        )
    )
    stages.append(
        Stage(
            "export gnm",
            lambda w: ["export", "gnm", str(base), "-o", str(w / "gnm"), "--workers", "1"],
            lambda w: shutil.rmtree(w / "gnm", ignore_errors=True),
            lambda w: tree_digest(w / "gnm"),
            lambda w: dataset_intact(base, {}),
            committed=lambda w: (w / "gnm").exists(),
        )
    )
    stages.append(
        set_stage(
            "label classifier",
            "labels",
            "grass_cnn",
            lambda w: [
                "label",
                "classifier",
                str(w / "ds"),
                "--name",
                "grass_cnn",
                "--train-on",
                "grass",
                "--epochs",
                "1",
                "--threads",
                "1",
                "--workers",
                "1",
            ],
            ["labels/grass"],
        )
    )
    stages.append(
        set_stage(
            "reward",
            "rewards",
            "r_grass",
            lambda w: ["reward", str(w / "ds"), "--name", "r_grass", "--spec", "-1 + 0.75 * grass"],
            ["labels/grass", "labels/grass_cnn"],
        )
    )

    train_args = ["--steps", "30", "--batch-size", "8", "--threads", "1", "--checkpoint-every", "5", "--no-progress"]

    def train_argv(w: Path) -> list[str]:
        return ["train", str(base), "--reward", "r_grass", "-o", str(w / "run"), *train_args]

    def train_rerun(w: Path) -> list[str]:
        return train_argv(w) + (["--resume"] if (w / "run" / "run.json").is_file() else ["--overwrite"])

    def run_intact(w: Path) -> list[str]:
        problems = Dataset(base).check()
        if (w / "run" / "checkpoint.pt").is_file():
            try:
                run_result(w / "run")
            except Exception as err:  # noqa: BLE001
                problems.append(f"checkpoint does not load: {err}")
        return problems

    stages.append(
        Stage(
            "train",
            train_argv,
            lambda w: shutil.rmtree(w / "run", ignore_errors=True),
            lambda w: run_result(w / "run"),
            run_intact,
            rerun=train_rerun,
        )
    )

    def graph_intact(w: Path) -> list[str]:
        if not (w / "graph").exists():
            return []
        try:
            graph_result(w / "graph")
        except Exception as err:  # noqa: BLE001
            return [f"graph does not load: {err}"]
        return []

    stages.append(
        Stage(
            "graph build",
            lambda w: (
                ["graph", "build", str(base), "--run", str(root / "ref-train" / "run"), "-o", str(w / "graph")]
                + ["--threads", "1"]
            ),
            lambda w: shutil.rmtree(w / "graph", ignore_errors=True),
            lambda w: graph_result(w / "graph"),
            graph_intact,
            committed=lambda w: (w / "graph").exists(),
        )
    )
    return stages


def run_stage(
    stage: Stage, root: Path, kills: int, rng: np.random.Generator, base: Path, progress: bool = False
) -> Count:
    count = Count(problems=[])
    ref = root / f"ref-{stage.name.replace(' ', '-')}"
    ref.mkdir(parents=True, exist_ok=True)
    stage.prepare(ref)
    code, seconds = run_cli(stage.argv(ref), ref)
    if code != 0:
        raise RuntimeError(f"{stage.name}: the reference run failed: {(ref / 'cli.err').read_text()[-2000:]}")
    count.reference_s = seconds
    expected = stage.result(ref)
    if stage.name == "convert recon":
        shutil.copytree(ref / "ds", base)
    elif stage.name.startswith(("label", "reward")):
        shutil.rmtree(base)
        shutil.copytree(ref / "ds", base, ignore=shutil.ignore_patterns(".staging"))
    work = root / f"work-{stage.name.replace(' ', '-')}"
    work.mkdir(parents=True, exist_ok=True)
    while count.kills < kills and count.attempts < 3 * kills:
        count.attempts += 1
        stage.prepare(work)
        at = float(rng.uniform(0, seconds))
        code, took = run_cli(stage.argv(work), work, kill_after=at)
        if code is not None:
            count.finished_first += 1
            seconds = min(seconds, took)  # the reference ran slower: draw the next moments within this run
            continue
        count.kills += 1
        problems = stage.intact(work)
        if problems:
            count.problems.append(f"kill at {at:.2f} s: not intact: {problems[:3]}")
        else:
            count.intact += 1
        argv = stage.rerun(work) if stage.rerun else stage.argv(work)
        if stage.committed is not None and stage.committed(work):
            count.committed_first += 1
            code = 0
        else:
            code, _ = run_cli(argv, work)
        if code != 0:
            count.problems.append(f"kill at {at:.2f} s: re-run exit {code}: {(work / 'cli.err').read_text()[-300:]}")
            continue
        if stage.result(work) == expected:
            count.resumed_equal += 1
        else:
            count.problems.append(f"kill at {at:.2f} s: re-run differs from the uninterrupted run")
        if progress:
            print(
                f"    {stage.name}: kill {count.kills} at {at:.2f} s: intact {count.intact}, "
                f"resumed-equal {count.resumed_equal}",
                flush=True,
            )
    return count


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--kills", type=int, default=20, help="kills per stage")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--only", nargs="+", default=None, metavar="STAGE", help="e.g. 'label hsv'")
    parser.add_argument("--progress", action="store_true", help="a line per kill")
    args = parser.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    preload()
    rng = np.random.default_rng(args.seed)
    ok = True
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="crash-") as tmp:
        root = Path(tmp)
        stages = build_stages(root)
        print(f"{len(stages)} stages, {args.kills} kills each, seed {args.seed}")
        print(
            f"  {'stage':<18} {'kills':>5} {'intact':>6} {'resumed-equal':>13}   reference s   finished first   "
            "committed first"
        )
        if args.only:
            last = max(i for i, st in enumerate(stages) if st.name in args.only)
            stages = stages[: last + 1]
        for stage in stages:
            # every stage up to the last one asked runs its reference (later stages start from their results)
            kills = args.kills if not args.only or stage.name in args.only else 0
            c = run_stage(stage, root, kills, rng, root / "base", progress=args.progress)
            if kills == 0:
                continue
            print(
                f"  {stage.name:<18} {c.kills:5d} {c.intact:6d} {c.resumed_equal:13d}   {c.reference_s:11.2f}   "
                f"{c.finished_first:14d}   {c.committed_first:15d}",
                flush=True,
            )
            for p in (c.problems or [])[:5]:
                print(f"      {p}")
            ok &= c.kills >= kills and c.intact == c.kills and c.resumed_equal == c.kills
    print(f"{'all intact and resumed-equal' if ok else 'FAILED'}; {time.monotonic() - t0:.0f} s")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
