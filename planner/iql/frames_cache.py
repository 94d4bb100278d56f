"""Decoded, resized frames of a dataset in one memory-mapped ``.npy`` file, so training never decodes JPEG.

The file is ``(N, h, w, 3)`` uint8 in **RGB** order (the order ReViND's networks saw), keyed by the dataset
fingerprint, the size and the decoding recipe; it lives in ``DATASET/.cache/`` or in ``$REVIND_CACHE``.
It is written once, atomically (temporary sibling, then rename), and reused by every later run and by the
graph builder for node images. :func:`decode_frame` is the one decoding recipe, shared with
:meth:`planner.iql.trained.TrainedRun.preprocess`. The cache is built on the training machine with threads
(it has no ``--engine ray``): ``python tests/benchmarks/bench_ray.py`` measures Ray tasks against it.
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import os
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from datatools import images
from datatools.atomic import atomic_npy
from datatools.dataset import Dataset

DEFAULT_SIZE = (64, 48)
INTERPOLATION = "area"
"""Resize with OpenCV's INTER_AREA (pixel-area averaging), after libjpeg's DCT downscaling."""
RECIPE_VERSION = 1
CACHE_ENV = "REVIND_CACHE"


def decode_frame(jpeg: bytes, size: tuple[int, int] = DEFAULT_SIZE) -> NDArray[np.uint8]:
    """One JPEG -> RGB uint8 ``(h, w, 3)``: libjpeg reduced decode, INTER_AREA resize, BGR->RGB."""
    bgr = images.decode_resized(jpeg, size, INTERPOLATION, reduced=True)
    return np.asarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), dtype=np.uint8)


def resize_bgr(image_bgr: NDArray[np.uint8], size: tuple[int, int] = DEFAULT_SIZE) -> NDArray[np.uint8]:
    """A decoded BGR image (e.g. from the simulator) -> RGB uint8 ``(h, w, 3)`` at ``size`` (INTER_AREA)."""
    img = image_bgr
    if (img.shape[1], img.shape[0]) != tuple(size):
        img = np.asarray(cv2.resize(img, tuple(size), interpolation=images.INTERPOLATIONS[INTERPOLATION]))
    return np.asarray(cv2.cvtColor(img, cv2.COLOR_BGR2RGB), dtype=np.uint8)


def decode_frames_rgb(
    jpegs: Sequence[bytes], size: tuple[int, int] = DEFAULT_SIZE, workers: int = 1
) -> NDArray[np.uint8]:
    """Many JPEGs -> ``(N, h, w, 3)`` uint8 RGB (OpenCV releases the GIL, so threads help)."""
    w, h = size
    out = np.empty((len(jpegs), h, w, 3), dtype=np.uint8)
    if workers <= 1 or len(jpegs) < 64:
        for i, jpeg in enumerate(jpegs):
            out[i] = decode_frame(jpeg, size)
        return out

    def work(i: int) -> None:
        out[i] = decode_frame(jpegs[i], size)

    with cf.ThreadPoolExecutor(workers) as pool:
        list(pool.map(work, range(len(jpegs))))
    return out


def cache_dir(dataset: Dataset) -> Path:
    env = os.environ.get(CACHE_ENV)
    return Path(env) if env else dataset.path / ".cache"


def cache_path(dataset: Dataset, size: tuple[int, int] = DEFAULT_SIZE) -> Path:
    key = f"{dataset.fingerprint}:{size[0]}x{size[1]}:{INTERPOLATION}:reduced:rgb:v{RECIPE_VERSION}"
    digest = hashlib.sha256(key.encode()).hexdigest()[:20]
    return cache_dir(dataset) / f"frames-{size[0]}x{size[1]}-{digest}.npy"


def frames_for(
    dataset: Dataset,
    size: tuple[int, int] = DEFAULT_SIZE,
    *,
    progress: bool = False,
    workers: int | None = None,
) -> np.memmap:
    """The dataset's frames as a read-only memmap ``(N, h, w, 3)`` uint8 RGB, decoding them on first use."""
    path = cache_path(dataset, size)
    if not path.is_file():
        _write_cache(dataset, size, path, progress, workers or min(4, os.cpu_count() or 1))
    frames = np.load(path, mmap_mode="r")
    w, h = size
    if frames.shape != (dataset.num_frames, h, w, 3) or frames.dtype != np.uint8:
        # A cache file of another shape under this key cannot be ours: rebuild it.
        path.unlink()
        return frames_for(dataset, size, progress=progress, workers=workers)
    return frames


def _write_cache(dataset: Dataset, size: tuple[int, int], path: Path, progress: bool, workers: int) -> None:
    w, h = size
    with atomic_npy(path, np.uint8, (dataset.num_frames, h, w, 3)) as out:
        row = 0
        bar = tqdm(total=dataset.num_frames, desc="decoding frames", unit="frame", disable=not progress)
        for batch in dataset.iter_batches(["image"], batch_size=1024):
            jpegs = batch.column(0).to_pylist()
            out[row : row + len(jpegs)] = decode_frames_rgb(jpegs, size, workers)
            row += len(jpegs)
            bar.update(len(jpegs))
        bar.close()
