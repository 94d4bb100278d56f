"""The training loop shared by IQL and the baselines: updates, progress, metrics and checkpoints.

:func:`train_in` runs a learner in a run directory: it resumes from ``checkpoint.pt`` (the learner's state
and the metrics rows so far) or starts a new ``run.json``, and each checkpoint saves the learner, the
metrics and the run's step and status together. A run is a sequence of :class:`Phase` s over one step
count (IQL: end to end, then heads on cached features); a resumed run goes on in the phase of its step.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from tqdm import tqdm

from planner.iql.config import IQLConfig
from planner.iql.learner import TorchBatch
from planner.iql.metrics import MetricsLog
from planner.iql.prefetch import Prefetcher
from planner.iql.run import RunDir, RunMeta


class Learner(Protocol):
    """What the loop needs of a learner (:class:`planner.iql.learner.IQLLearner`, the baselines' BC)."""

    config: IQLConfig

    def update(self, batch: TorchBatch, *, features_given: bool = False) -> dict[str, float]: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


@dataclass(frozen=True)
class Phase:
    """Updates up to step ``end`` on the batches that ``batches()`` returns when the phase starts."""

    end: int
    batches: Callable[[], Callable[[int], TorchBatch]]
    """Called once, at the phase's first step of this process (so it may depend on the earlier phases)."""
    features_given: bool = False
    desc: str = "training"


def run_updates(
    learner: Learner,
    batch_at: Callable[[int], TorchBatch],
    start_step: int,
    end_step: int,
    *,
    features_given: bool = False,
    metrics: MetricsLog | None = None,
    on_checkpoint: Callable[[int], None] | None = None,
    progress: bool = False,
    prefetch: bool = True,
    desc: str = "training",
) -> Iterator[int]:
    """Run updates ``start_step + 1 .. end_step`` on ``batch_at(step)``; yields each finished step."""
    cfg = learner.config
    steps = range(start_step + 1, end_step + 1)
    fetch = Prefetcher(batch_at, steps) if prefetch else None
    bar = tqdm(total=end_step, initial=start_step, desc=desc, unit="step", disable=not progress)
    t_last, s_last = time.perf_counter(), start_step
    try:
        for step in steps:
            batch = fetch.get() if fetch is not None else batch_at(step)
            info = learner.update(batch, features_given=features_given)
            if metrics is not None:
                metrics.add(info)
            bar.update(1)
            if step % cfg.log_every == 0 or step == end_step:
                now = time.perf_counter()
                rate = (step - s_last) / max(now - t_last, 1e-9)
                t_last, s_last = now, step
                if metrics is not None:
                    metrics.flush_row(step, {"steps_per_s": rate})
                    metrics.write()
                postfix = {"steps/s": f"{rate:.1f}"}
                postfix.update({k.split("/")[0] + ":q": f"{v:.3g}" for k, v in info.items() if k.endswith("/q_loss")})
                bar.set_postfix(postfix, refresh=False)
            if on_checkpoint is not None and (step % cfg.checkpoint_every == 0 or step == end_step):
                on_checkpoint(step)
            yield step
    finally:
        if fetch is not None:
            fetch.close()
        bar.close()


def _resume_or_start(
    directory: RunDir, learner: Learner, resumed: RunMeta | None, new_meta: Callable[[], RunMeta], resume: bool
) -> tuple[int, list[dict[str, float]], RunMeta]:
    """(start step, metrics rows, run.json): from the last checkpoint on ``resume``, else a new run.json."""
    if resume and directory.has_checkpoint():
        assert resumed is not None
        state = directory.load_checkpoint()
        learner.load_state_dict(state["learner"])
        start = int(state["step"])
        return start, [r for r in json.loads(state["metrics"]) if r["step"] <= start], resumed
    directory.path.mkdir(parents=True, exist_ok=resume)
    meta = new_meta()
    directory.write_meta(meta)
    return 0, [], meta


def train_in(
    directory: RunDir,
    learner: Learner,
    batch_at: Callable[[int], TorchBatch],
    *,
    resumed: RunMeta | None,
    new_meta: Callable[[], RunMeta],
    resume: bool,
    stop_after: int | None,
    features_given: bool = False,
    progress: bool = False,
    desc: str = "training",
) -> None:
    """Train ``learner`` in ``directory`` up to ``learner.config.steps`` (or ``stop_after`` more steps)."""
    phase = Phase(learner.config.steps, lambda: batch_at, features_given, desc)
    train_phases(
        directory,
        learner,
        [phase],
        resumed=resumed,
        new_meta=new_meta,
        resume=resume,
        stop_after=stop_after,
        progress=progress,
    )


def train_phases(
    directory: RunDir,
    learner: Learner,
    phases: Sequence[Phase],
    *,
    resumed: RunMeta | None,
    new_meta: Callable[[], RunMeta],
    resume: bool,
    stop_after: int | None,
    progress: bool = False,
) -> None:
    """Train ``learner`` in ``directory`` through ``phases`` (or ``stop_after`` more steps); the run is
    complete at the last phase's end."""
    config = learner.config
    total = phases[-1].end if phases else 0
    start, rows, meta = _resume_or_start(directory, learner, resumed, new_meta, resume)
    metrics = MetricsLog(directory.metrics_path, rows)

    def checkpoint(step: int) -> None:
        directory.save_checkpoint({"step": step, "learner": learner.state_dict(), "metrics": json.dumps(metrics.rows)})
        metrics.write()
        meta.step = step
        meta.status = "complete" if step >= total else "training"
        meta.config_json = config.to_json()
        directory.write_meta(meta)

    end = total if stop_after is None else min(total, start + stop_after)
    first = start
    for phase in phases:
        phase_end = min(phase.end, end)
        if phase_end <= first:
            continue
        for _ in run_updates(
            learner,
            phase.batches(),
            first,
            phase_end,
            features_given=phase.features_given,
            metrics=metrics,
            on_checkpoint=checkpoint,
            progress=progress,
            desc=phase.desc,
        ):
            pass
        first = phase_end
    if end == start:
        checkpoint(start)
