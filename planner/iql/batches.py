"""Relabelled training batches from images, cached encoder features or vectors, drawn per step."""

from __future__ import annotations

import numpy as np

from planner.iql.config import IQLConfig
from planner.iql.learner import TorchBatch, to_torch_batch
from planner.iql.sampler import GoalSampler, random_crop


class Batches:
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


class ImageBatches(Batches):
    """Randomly cropped frames from the uint8 frame cache ``(N, h, w, 3)``."""

    def make(self, rng: np.random.Generator) -> TorchBatch:
        rb = self.sampler.sample(rng, self.config.batch_size)
        pad = self.config.crop_pad
        obs = random_crop(self.source[rb.frame], pad, rng)
        next_obs = random_crop(self.source[rb.next_frame], pad, rng)
        return to_torch_batch(rb, obs, next_obs)


class FeatureBatches(Batches):
    """Cached encoder features ``(crops, N, F)`` of a frozen encoder (a random cached crop per sample)."""

    def make(self, rng: np.random.Generator) -> TorchBatch:
        rb = self.sampler.sample(rng, self.config.batch_size)
        crops = self.source.shape[0]
        obs = self.source[rng.integers(0, crops, len(rb.frame)), rb.frame]
        next_obs = self.source[rng.integers(0, crops, len(rb.frame)), rb.next_frame]
        return to_torch_batch(rb, obs, next_obs)


class VectorBatches(Batches):
    """Low-dimensional observations ``(N, D)`` (known-answer tests, baselines)."""

    def make(self, rng: np.random.Generator) -> TorchBatch:
        rb = self.sampler.sample(rng, self.config.batch_size)
        return to_torch_batch(rb, self.source[rb.frame], self.source[rb.next_frame])
