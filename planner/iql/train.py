"""Training: the IQL update over all heads with one encoder pass, the data pipelines, and the loop.

One update (per batch, all heads at once):

* the encoder runs once on ``s`` (with gradient) and once on ``s'`` (without), for all heads together;
  value and actor heads see detached features;
* per head: ``L_V`` (expectile of the target twin-Q minimum), ``L_Q`` (regression to r + γ·m·V(s', g)),
  ``L_π`` (AWR); the losses are summed and stepped by three Adam optimisers (critic = encoder + every Q,
  values, actors), then every target Q moves by Polyak averaging.

The target network is a Polyak copy of each head's twin Q, applied to the current (detached) encoder
features: the encoder itself has no target copy, which saves a third encoder pass per step.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import queue
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from datatools.atomic import atomic_npy, atomic_write_bytes
from datatools.dataset import Dataset
from datatools.paper_rewards import DISTANCE
from datatools.threads import keeps_torch_threads
from labelers.rewards import load_reward
from planner.iql.config import IQLConfig
from planner.iql.errors import TrainingInputError
from planner.iql.frames_cache import cache_dir, frames_for
from planner.iql.losses import awr_actor_loss, polyak_update, q_loss, value_loss
from planner.iql.networks import IQLModel, build_model
from planner.iql.run import (
    CHECKPOINT_FILE,
    METRICS_FILE,
    TrainedRun,
    load_checkpoint,
    load_run,
    now_utc,
    prepare_run_dir,
    save_checkpoint,
    write_run_meta,
)
from planner.iql.sampler import GoalSampler, RelabelledBatch, TrajectoryData, random_crop


@dataclass
class TorchBatch:
    """Model inputs of one update: observations are uint8 images, vectors, or cached features."""

    obs: torch.Tensor
    next_obs: torch.Tensor
    goal: torch.Tensor
    next_goal: torch.Tensor
    action: torch.Tensor
    reward: torch.Tensor
    """(B, heads)."""
    mask: torch.Tensor
    terminal_fraction: float = 0.0
    collision_fraction: float = 0.0


def to_torch_batch(rb: RelabelledBatch, obs: np.ndarray, next_obs: np.ndarray) -> TorchBatch:
    return TorchBatch(
        obs=torch.from_numpy(np.ascontiguousarray(obs)),
        next_obs=torch.from_numpy(np.ascontiguousarray(next_obs)),
        goal=torch.from_numpy(rb.goal),
        next_goal=torch.from_numpy(rb.next_goal),
        action=torch.from_numpy(rb.action),
        reward=torch.from_numpy(rb.reward),
        mask=torch.from_numpy(rb.mask),
        terminal_fraction=rb.terminal_fraction,
        collision_fraction=rb.collision_fraction,
    )


# ------------------------------------------------------------------------------------------ the learner


class IQLLearner:
    """Owns the model, the target Qs and the optimisers; :meth:`update` is one gradient step."""

    def __init__(self, model: IQLModel, config: IQLConfig, *, train_encoder: bool = True) -> None:
        self.model = model
        self.config = config
        self.train_encoder = train_encoder
        self.target = model.target_q()
        heads = model.heads.values()
        critic = [p for h in heads for p in h.q.parameters()]
        if train_encoder:
            critic += list(model.encoder.parameters())
        else:
            for p in model.encoder.parameters():
                p.requires_grad_(False)
        lr = config.learning_rate
        self.critic_opt = torch.optim.Adam(critic, lr=lr, fused=True)
        self.value_opt = torch.optim.Adam([p for h in heads for p in h.value.parameters()], lr=lr, fused=True)
        self.actor_opt = torch.optim.Adam([p for h in heads for p in h.actor.parameters()], lr=lr, fused=True)
        self.optimizers = {"critic": self.critic_opt, "value": self.value_opt, "actor": self.actor_opt}

    def features(self, batch: TorchBatch, features_given: bool) -> tuple[torch.Tensor, torch.Tensor]:
        """Encoder features of ``s`` (with gradient, for the critics) and ``s'`` (without: only V(s') uses
        them), each computed once per batch and shared by every head."""
        if features_given:
            return batch.obs, batch.next_obs
        with torch.no_grad():
            next_feat = self.model.encoder(batch.next_obs)
        if self.train_encoder:
            return self.model.encoder(batch.obs), next_feat
        with torch.no_grad():
            return self.model.encoder(batch.obs), next_feat

    def update(self, batch: TorchBatch, *, features_given: bool = False) -> dict[str, float]:
        cfg = self.config
        feat, next_feat = self.features(batch, features_given)
        fixed, next_fixed = feat.detach(), next_feat.detach()
        state_goal = torch.cat([fixed, batch.goal], 1)
        next_state_goal = torch.cat([next_fixed, batch.next_goal], 1)
        critic_in = torch.cat([feat, batch.goal, batch.action], 1)
        fixed_in = torch.cat([fixed, batch.goal, batch.action], 1)
        total = feat.new_zeros(())
        info: dict[str, float] = {}
        for k, name in enumerate(self.model.head_names):
            head = self.model.heads[name]
            with torch.no_grad():
                tq1, tq2 = self.target[name](fixed_in)
                next_v = head.v(next_state_goal)
            v = head.v(state_goal)
            lv, iv = value_loss(v, tq1, tq2, cfg.expectile)
            q1, q2 = head.q(critic_in)
            lq, iq = q_loss(q1, q2, batch.reward[:, k], batch.mask, next_v, cfg.gamma)
            log_prob = head.actor.log_prob(state_goal, batch.action)
            la, ia = awr_actor_loss(log_prob, torch.minimum(tq1, tq2), v, cfg.beta, cfg.awr_weight_cap)
            total = total + lv + lq + la
            for key, value in {**iv, **iq, **ia}.items():
                info[f"{name}/{key}"] = value
        for opt in self.optimizers.values():
            opt.zero_grad(set_to_none=True)
        total.backward()
        for opt in self.optimizers.values():
            opt.step()
        for name in self.model.head_names:
            polyak_update(self.target[name], self.model.heads[name].q, cfg.polyak)
        info["terminal_fraction"] = batch.terminal_fraction
        info["collision_fraction"] = batch.collision_fraction
        return info

    def state_dict(self) -> dict[str, Any]:
        return {
            "model": self.model.state_dict(),
            "target": self.target.state_dict(),
            "optimizers": {k: o.state_dict() for k, o in self.optimizers.items()},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.model.load_state_dict(state["model"])
        self.target.load_state_dict(state["target"])
        for k, o in self.optimizers.items():
            o.load_state_dict(state["optimizers"][k])


# ------------------------------------------------------------------------------------- data pipelines


class _Batches:
    """Relabelled batches; ``at(step)`` draws batch ``step`` from its own RNG ``(seed, step)``, so a batch
    depends only on the seed and the step: prefetching, resuming and re-running give the same batches."""

    def __init__(
        self, sampler: GoalSampler, source: np.ndarray, config: IQLConfig, rng: np.random.Generator | None = None
    ) -> None:
        self.sampler, self.source, self.config = sampler, source, config
        self.rng = rng if rng is not None else np.random.default_rng(config.seed)

    def next(self) -> TorchBatch:
        return self.make(self.rng)

    def at(self, step: int) -> TorchBatch:
        return self.make(np.random.default_rng((self.config.seed, step)))

    def make(self, rng: np.random.Generator) -> TorchBatch:
        raise NotImplementedError


class ImageBatches(_Batches):
    """Randomly cropped frames from the uint8 frame cache ``(N, h, w, 3)``."""

    def make(self, rng: np.random.Generator) -> TorchBatch:
        rb = self.sampler.sample(rng, self.config.batch_size)
        pad = self.config.crop_pad
        obs = random_crop(self.source[rb.frame], pad, rng)
        next_obs = random_crop(self.source[rb.next_frame], pad, rng)
        return to_torch_batch(rb, obs, next_obs)


class FeatureBatches(_Batches):
    """Cached encoder features ``(crops, N, F)`` of a frozen encoder (a random cached crop per sample)."""

    def make(self, rng: np.random.Generator) -> TorchBatch:
        rb = self.sampler.sample(rng, self.config.batch_size)
        crops = self.source.shape[0]
        obs = self.source[rng.integers(0, crops, len(rb.frame)), rb.frame]
        next_obs = self.source[rng.integers(0, crops, len(rb.frame)), rb.next_frame]
        return to_torch_batch(rb, obs, next_obs)


class VectorBatches(_Batches):
    """Low-dimensional observations ``(N, D)`` (known-answer tests, baselines)."""

    def make(self, rng: np.random.Generator) -> TorchBatch:
        rb = self.sampler.sample(rng, self.config.batch_size)
        return to_torch_batch(rb, self.source[rb.frame], self.source[rb.next_frame])


class Prefetcher:
    """Makes the batches of ``steps`` in a background thread, ``depth`` ahead of the learner, so a step
    never waits for sampling and cropping (numpy releases the GIL in the big copies)."""

    def __init__(self, make: Callable[[int], TorchBatch], steps: range, depth: int = 3) -> None:
        self._queue: queue.Queue = queue.Queue(maxsize=depth)
        self._stop = threading.Event()

        def work() -> None:
            for step in steps:
                if self._stop.is_set():
                    return
                try:
                    item: Any = make(step)
                except BaseException as err:  # noqa: BLE001 - handed to the consumer
                    item = err
                while not self._stop.is_set():
                    try:
                        self._queue.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue

        self._thread = threading.Thread(target=work, name="iql-prefetch", daemon=True)
        self._thread.start()

    def get(self) -> TorchBatch:
        item = self._queue.get()
        if isinstance(item, BaseException):
            raise item
        return item

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


# --------------------------------------------------------------------------------------------- metrics


class MetricsLog:
    """Averages of the update infos over each logging interval, written to ``metrics.csv`` atomically."""

    def __init__(self, path: Path, rows: list[dict[str, float]] | None = None) -> None:
        self.path = path
        self.rows: list[dict[str, float]] = list(rows or [])
        self._sums: dict[str, float] = {}
        self._count = 0

    def add(self, info: dict[str, float]) -> None:
        for k, v in info.items():
            self._sums[k] = self._sums.get(k, 0.0) + v
        self._count += 1

    def flush_row(self, step: int, extra: dict[str, float]) -> dict[str, float]:
        row = {"step": float(step), **extra, **{k: v / max(1, self._count) for k, v in self._sums.items()}}
        self.rows.append(row)
        self._sums, self._count = {}, 0
        return row

    def write(self) -> None:
        if not self.rows:
            return
        names: list[str] = []
        for row in self.rows:
            names += [k for k in row if k not in names]
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=names)
        writer.writeheader()
        for row in self.rows:
            writer.writerow({k: (int(v) if k == "step" else f"{v:.6g}") for k, v in row.items()})
        atomic_write_bytes(self.path, buf.getvalue().encode())


def run_updates(
    learner: IQLLearner,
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


# ------------------------------------------------------------------------------------ whole runs


def read_rewards(dataset: Dataset, names: Sequence[str]) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Reward columns (row-aligned, strictly negative) and their set metadata, checked."""
    if not names:
        raise TrainingInputError("no reward given", field="reward", hint="pass --reward NAME (see `revind info`)")
    if len(set(names)) != len(names):
        raise TrainingInputError(f"reward names repeat: {list(names)}", field="reward")
    rewards, specs = {}, {}
    for name in names:
        if name == DISTANCE:
            raise TrainingInputError(
                f"{DISTANCE!r} is the built-in head (reward -1 per step) of every run",
                field="reward",
                hint="name the reward set otherwise",
            )
        reward = load_reward(dataset, name)
        values, meta = reward.values, reward.meta
        if not np.all(np.isfinite(values)) or not np.all(values < 0):
            raise TrainingInputError(
                "rewards must be finite and strictly negative",
                path=dataset.column_set_dir("rewards", name),
                field="reward",
                hint="recompute it with `revind reward` (r = -k with k > 0)",
            )
        rewards[name] = values
        specs[name] = {k: meta.get(k) for k in ("spec", "params", "key", "created_at", "labels") if k in meta}
    return rewards, specs


def crop_features(
    run: TrainedRun, frames: np.ndarray, crops: int, seed: int, cache: Path, progress: bool = False
) -> np.ndarray:
    """Encoder features ``(crops, N, F)`` of ``crops`` random crops per frame, cached as one .npy file."""
    key = f"{run.fingerprint}:{len(frames)}:{crops}:{seed}:{run.config.crop_pad}"
    path = cache / f"features-{hashlib.sha256(key.encode()).hexdigest()[:20]}.npy"
    if path.is_file():
        return np.load(path, mmap_mode="r")
    rng = np.random.default_rng(seed)
    chunk = 1024
    with atomic_npy(path, np.float32, (crops, len(frames), run.config.feature_dim)) as out:
        bar = tqdm(total=crops * len(frames), desc="encoding crops", unit="frame", disable=not progress)
        for c in range(crops):
            for i in range(0, len(frames), chunk):
                batch = random_crop(np.asarray(frames[i : i + chunk]), run.config.crop_pad, rng)
                out[c, i : i + len(batch)] = run.encode(batch)
                bar.update(len(batch))
        bar.close()
    return np.load(path, mmap_mode="r")


def _check_encoder_compatible(config: IQLConfig, source: IQLConfig) -> IQLConfig:
    """The new run keeps the source run's encoder shape (and image size, crop padding)."""
    fields = ("encoder_channels", "encoder_blocks", "feature_dim", "image_width", "image_height", "crop_pad")
    return config.replace(**{f: getattr(source, f) for f in fields})


@keeps_torch_threads
def train(
    dataset_path: str | Path,
    rewards: Sequence[str],
    output: str | Path,
    config: IQLConfig,
    *,
    resume: bool = False,
    overwrite: bool = False,
    encoder_from: str | Path | None = None,
    progress: bool = False,
    stop_after: int | None = None,
) -> Path:
    """Train (or resume) a run: heads for ``rewards`` plus the distance head. Returns the run directory.

    ``stop_after`` ends the process's work after that many steps of this call (checkpointed), as a kill
    would; ``--resume`` continues from the last checkpoint.
    """
    dataset = Dataset(dataset_path)
    run_dir = Path(output)
    resumed, rewards = prepare_run_dir(run_dir, dataset.fingerprint, rewards, resume=resume, overwrite=overwrite)
    meta: dict[str, Any] = resumed or {}
    if resumed is not None:
        encoder_from = resumed.get("encoder_from", {}).get("run") if resumed.get("encoder_from") else None
    config.validate()
    if config.threads:
        torch.set_num_threads(int(config.threads))
    reward_values, specs = read_rewards(dataset, rewards)

    source = None
    if encoder_from is not None:
        source = load_run(encoder_from)
        config = _check_encoder_compatible(config, source.config)

    torch.manual_seed(config.seed)
    data = TrajectoryData.from_dataset(dataset, config.goal_source)
    sampler = GoalSampler(data, reward_values, config)
    model = build_model(config, sampler.head_names)
    frames = frames_for(dataset, config.image_size, progress=progress)
    if source is not None:
        model.encoder.load_state_dict(source.model.encoder.state_dict())
        feats = crop_features(source, frames, config.feature_crops, config.seed, cache_dir(dataset), progress)
        batches: _Batches = FeatureBatches(sampler, feats, config)
    else:
        batches = ImageBatches(sampler, frames, config)
    learner = IQLLearner(model, config, train_encoder=source is None)

    start = 0
    metrics_rows: list[dict[str, float]] = []
    if resume and (run_dir / CHECKPOINT_FILE).is_file():
        state = load_checkpoint(run_dir)
        learner.load_state_dict(state["learner"])
        start = int(state["step"])
        metrics_rows = [r for r in json.loads(state["metrics"]) if r["step"] <= start]
    else:
        run_dir.mkdir(parents=True, exist_ok=resume)
        meta = {
            "created_at": now_utc(),
            "status": "training",
            "step": 0,
            "config": config.to_json(),
            "reward_names": list(rewards),
            "head_names": sampler.head_names,
            "rewards": specs,
            "dataset": {
                "path": str(dataset.path.resolve()),
                "fingerprint": dataset.fingerprint,
                "num_frames": dataset.num_frames,
                "name": dataset.meta.name,
            },
            "max_training_rho": sampler.goal_distance_percentile(99.0, seed=config.seed),
            "encoder_from": None
            if source is None
            else {"run": str(source.run_dir.resolve()), "fingerprint": source.fingerprint},
            "image_size": list(config.image_size),
            "target_network": "Polyak copy of each head's twin Q on the current encoder's features",
            "awr_convention": "weight = min(exp(beta * (Q - V)), awr_weight_cap)",
        }
        write_run_meta(run_dir, meta)
    metrics = MetricsLog(run_dir / METRICS_FILE, metrics_rows)

    def checkpoint(step: int) -> None:
        save_checkpoint(
            run_dir,
            {
                "step": step,
                "learner": learner.state_dict(),
                "metrics": json.dumps(metrics.rows),
            },
        )
        metrics.write()
        meta.update(step=step, status="complete" if step >= config.steps else "training", config=config.to_json())
        write_run_meta(run_dir, meta)

    end = config.steps if stop_after is None else min(config.steps, start + stop_after)
    for _ in run_updates(
        learner,
        batches.at,
        start,
        end,
        features_given=source is not None,
        metrics=metrics,
        on_checkpoint=checkpoint,
        progress=progress,
    ):
        pass
    if end == start:
        checkpoint(start)
    return run_dir
