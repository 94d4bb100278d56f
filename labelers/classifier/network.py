"""The classifier's network: build, train, predict, and its weights as bytes (torch is imported on first use)."""

from __future__ import annotations

import io
import json
from typing import Any

import numpy as np
from numpy.typing import NDArray

from datatools import images
from labelers.classifier.config import ClassifierConfig

MODEL_DESCRIPTION = "SmallCnn (3x conv3x3-BN-ReLU-maxpool 16/32/64, flatten, dropout 0.3, linear)"
PREDICT_BATCH = 16
"""Frames per forward pass. Every pass has this shape (the last one padded), because torch's CPU
kernels give results that differ in the last bit with the batch's shape; so a frame's probability is
the same whichever engine, piece or batch it is computed in."""


def _torch() -> Any:
    import torch

    return torch


def build_model(size: tuple[int, int]) -> Any:
    from torch import nn

    w, h = size

    class SmallCnn(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            layers: list[Any] = []
            cin = 3
            for cout in (16, 32, 64):
                layers += [nn.Conv2d(cin, cout, 3, padding=1), nn.BatchNorm2d(cout), nn.ReLU(), nn.MaxPool2d(2)]
                cin = cout
            self.features = nn.Sequential(*layers)
            self.head = nn.Sequential(nn.Flatten(), nn.Dropout(0.3), nn.Linear(64 * (h // 8) * (w // 8), 1))

        def forward(self, x: Any) -> Any:
            return self.head(self.features(x)).squeeze(1)

    return SmallCnn()


def decode_frames_bgr(jpegs: list[bytes], size: tuple[int, int], src_size: tuple[int, int]) -> NDArray[np.uint8]:
    """(N, H, W, 3) uint8 BGR working images."""
    w, h = size
    out = np.empty((len(jpegs), h, w, 3), np.uint8)
    for i, j in enumerate(jpegs):
        out[i] = images.decode_resized(j, (w, h), "area", reduced=True, src_size=src_size)
    return out


def _to_tensor(batch: NDArray[np.uint8]) -> Any:
    torch = _torch()
    x = torch.from_numpy(np.ascontiguousarray(batch)).permute(0, 3, 1, 2).float()
    return x / 255.0 - 0.5


def predict(model: Any, frames: NDArray[np.uint8]) -> NDArray[np.float32]:
    """Probability of each frame, in fixed-shape passes of :data:`PREDICT_BATCH` frames."""
    torch = _torch()
    model.eval()
    out = []
    with torch.no_grad():
        for lo in range(0, len(frames), PREDICT_BATCH):
            chunk = frames[lo : lo + PREDICT_BATCH]
            n = len(chunk)
            if n < PREDICT_BATCH:
                chunk = np.concatenate([chunk, np.zeros((PREDICT_BATCH - n, *chunk.shape[1:]), chunk.dtype)])
            out.append(torch.sigmoid(model(_to_tensor(chunk))).numpy()[:n])
    return np.concatenate(out).astype(np.float32) if out else np.zeros(0, np.float32)


def train_classifier(
    frames: NDArray[np.uint8], targets: NDArray[np.float32], config: ClassifierConfig, *, progress: bool = False
) -> tuple[Any, list[float]]:
    """Train a fresh :func:`build_model` on (frames, targets); returns the model and per-epoch losses."""
    torch = _torch()
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed + 1)
    model = build_model(config.size)
    opt = torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    pos = float(np.sum(targets >= 0.5))
    neg = float(len(targets) - pos)
    pos_weight = torch.tensor(neg / pos if pos and neg else 1.0)
    loss_fn = torch.nn.BCEWithLogitsLoss(pos_weight=pos_weight)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, config.epochs))
    y_all = torch.from_numpy(targets.astype(np.float32))
    losses = []
    from tqdm import tqdm

    for _epoch in tqdm(range(config.epochs), desc="train", unit="epoch", disable=not progress):
        model.train()
        order = rng.permutation(len(frames))
        total = 0.0
        for lo in range(0, len(order), config.batch_size):
            idx = order[lo : lo + config.batch_size]
            if len(idx) < 2:
                continue  # batch norm needs two samples
            batch = frames[idx]
            if config.augment:
                batch = _augment(batch, rng)
            x = _to_tensor(batch)
            loss = loss_fn(model(x), y_all[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
        sched.step()
        losses.append(total / max(1, len(order)))
    model.eval()
    return model, losses


def _augment(batch: NDArray[np.uint8], rng: np.random.Generator) -> NDArray[np.uint8]:
    out = batch.astype(np.float32)
    flip = rng.random(len(out)) < 0.5
    out[flip] = out[flip, :, ::-1]
    gain = rng.uniform(0.8, 1.2, (len(out), 1, 1, 1))
    bias = rng.uniform(-15, 15, (len(out), 1, 1, 1))
    return np.clip(out * gain + bias, 0, 255).astype(np.uint8)


def state_bytes(model: Any, extra: dict[str, Any]) -> bytes:
    """The weights file: the state dict and ``extra`` (JSON), as ``torch.save`` writes them."""
    torch = _torch()
    buf = io.BytesIO()
    torch.save({"state": model.state_dict(), "extra": json.dumps(extra)}, buf)
    return buf.getvalue()


def load_state(data: bytes, size: tuple[int, int]) -> tuple[Any, dict[str, Any]]:
    """(model in eval mode, ``extra``) from :func:`state_bytes`' bytes, for a network of working ``size``."""
    torch = _torch()
    blob = torch.load(io.BytesIO(data), weights_only=True)
    model = build_model(size)
    model.load_state_dict(blob["state"])
    model.eval()
    return model, json.loads(blob["extra"])
