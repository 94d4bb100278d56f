"""HSV colour-threshold labeler: the ReViND grass and sunny detectors, and any thresholds of your own.

The paper's detector (docs/architecture.md, "Labels (HSV)"): resize the camera image to the 48x64 (h x w) view,
convert to OpenCV HSV (H in 0..179), and label a frame 1 when more than a third of the pixels of the
bottom-middle ninth (rows >= 2h/3, columns w/3..2w/3) are in range. Two corrections to the released
code, both deliberate:

- ReViND decoded with PIL (RGB) and called ``COLOR_RGB2HSV``; ``cv2.imdecode`` gives BGR, so we call
  ``COLOR_BGR2HSV`` (same HSV values as the original).
- The released code labels 1 when the count exceeds ``int(h*w/27)`` (113 at 48x64), a third of a
  nominal ninth; the region it counts is 16x21 = 336 pixels, a third of which is 112. We follow the
  stated rule, "more than a third of the region's pixels": at 48x64 the two differ only on frames with
  exactly 113 pixels in range.

Resizing uses a named interpolation (default ``area``: each working pixel is the mean of the source
pixels it covers, which is what libjpeg's DCT scaling approximates too).

Decoding (``decode``): ``full`` decodes every JPEG at full size and resizes; ``reduced`` lets libjpeg
decode at 1/2, 1/4 or 1/8 scale (the largest that still covers the working size) and resizes that,
which is faster but not pixel-identical; ``auto`` (default) uses reduced decoding only where it gives
the same answer: it decodes reduced, and decodes again at full size every frame whose in-range count
lies within ``verify_margin`` (a fraction of the region's pixels) of the threshold. The margin must
exceed the largest reduced-vs-full count difference; ``python -m labelers.hsv DATASET`` measures that
difference and both modes' label agreement for any dataset. ``auto`` decodes in full when the
interpolation is not ``area`` (a full-size ``linear`` resize samples a few source pixels per working
pixel, which a reduced decode does not reproduce) or when no reduction fits, and always for
``output="fraction"``, whose values would differ slightly.

Labelling a shard is a pure function of (frames, :class:`HsvConfig`): see :func:`label_shard`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any

import cv2
import numpy as np
import pyarrow as pa
from numpy.typing import NDArray

from datatools import images
from datatools.dataset import Dataset
from datatools.engines import LOCAL, EngineConfig
from datatools.errors import DatasetError
from labelers.engine import BatchJob, RunResult, read_shard_rows, run_column_set
from labelers.errors import LabelInputError

VERSION = 1
"""Part of every HSV set's parameters: bump it when a change alters labels, so old sets stop being current."""
DECODE_MODES = ("auto", "full", "reduced")
OUTPUTS = ("binary", "fraction")
# The region and threshold of ReViND's detectors, as fractions of the working image.
NINTH_BOTTOM_MIDDLE = (2 / 3, 1.0, 1 / 3, 2 / 3)


@dataclass(frozen=True)
class HsvConfig:
    """One HSV detector.

    lower, upper: inclusive OpenCV HSV bounds (H 0..179, S and V 0..255), as ``cv2.inRange`` takes them.
    region: (top, bottom, left, right) as fractions of the working image; pixel rows
        ``floor(top*h) .. floor(bottom*h)-1`` and columns ``floor(left*w) .. floor(right*w)-1``
        (the same integer rule as the ReViND code's ``int(shape * 2. / 3)``).
    fraction: label 1 when strictly more than this fraction of the region's pixels are in range.
    size: working image (width, height) the JPEG is resized to; ReViND's view is 64x48.
    interpolation: resize interpolation, one of ``datatools.images.INTERPOLATIONS``.
    decode: ``auto``, ``full`` or ``reduced`` (see the module docstring).
    verify_margin: with ``auto``, frames whose reduced-decode count is within this fraction of the
        region's pixels of the threshold are decoded again at full size.
    output: ``binary`` (0/1, the paper's label) or ``fraction`` (the in-range fraction itself).
    """

    lower: tuple[int, int, int]
    upper: tuple[int, int, int]
    region: tuple[float, float, float, float] = NINTH_BOTTOM_MIDDLE
    fraction: float = 1 / 3
    size: tuple[int, int] = (64, 48)
    interpolation: str = "area"
    decode: str = "auto"
    verify_margin: float = 0.1
    output: str = "binary"

    def validate(self) -> HsvConfig:
        for name, bounds in (("lower", self.lower), ("upper", self.upper)):
            if len(bounds) != 3:
                raise LabelInputError(f"needs 3 values (H, S, V), got {list(bounds)}", field=name)
            h, s, v = bounds
            if not (0 <= h <= 179 and 0 <= s <= 255 and 0 <= v <= 255):
                raise LabelInputError(
                    f"{list(bounds)} out of range", field=name, hint="OpenCV HSV: H 0..179, S and V 0..255"
                )
        if any(lo > hi for lo, hi in zip(self.lower, self.upper, strict=True)):
            raise LabelInputError(f"lower {list(self.lower)} exceeds upper {list(self.upper)}", field="lower")
        top, bottom, left, right = self.region
        if not (0 <= top < bottom <= 1 and 0 <= left < right <= 1):
            raise LabelInputError(
                f"region {list(self.region)} is not 0 <= top < bottom <= 1, 0 <= left < right <= 1", field="region"
            )
        if not 0 <= self.fraction < 1:
            raise LabelInputError(f"fraction {self.fraction} not in [0, 1)", field="fraction")
        w, h = self.size
        if w < 1 or h < 1:
            raise LabelInputError(f"working size {w}x{h} is empty", field="size")
        r0, r1, c0, c1 = self.region_pixels()
        if r1 <= r0 or c1 <= c0:
            raise LabelInputError(f"region {list(self.region)} has no pixels at {w}x{h}", field="region")
        if self.interpolation not in images.INTERPOLATIONS:
            raise LabelInputError(
                f"unknown interpolation {self.interpolation!r}",
                field="interpolation",
                hint=f"one of {', '.join(images.INTERPOLATIONS)}",
            )
        if self.decode not in DECODE_MODES:
            raise LabelInputError(f"unknown decode mode {self.decode!r}", field="decode", hint="auto, full, reduced")
        if not 0 <= self.verify_margin <= 1:
            raise LabelInputError(f"verify_margin {self.verify_margin} not in [0, 1]", field="verify_margin")
        if self.output not in OUTPUTS:
            raise LabelInputError(f"unknown output {self.output!r}", field="output", hint="binary or fraction")
        return self

    def describe_bounds(self) -> str:
        """The bounds that restrict anything, e.g. ``H 28..86, S >= 50``."""
        parts = []
        for channel, lo, hi, top in zip("HSV", self.lower, self.upper, (179, 255, 255), strict=True):
            if lo > 0 and hi < top:
                parts.append(f"{channel} {lo}..{hi}")
            elif lo > 0:
                parts.append(f"{channel} >= {lo}")
            elif hi < top:
                parts.append(f"{channel} <= {hi}")
        return ", ".join(parts) or "every pixel"

    def region_pixels(self) -> tuple[int, int, int, int]:
        """(row0, row1, col0, col1), half-open, in the working image."""
        w, h = self.size
        top, bottom, left, right = self.region
        # The epsilon keeps 48 * (2/3) at 32, as int(48 * 2. / 3) is in the ReViND code.
        return (_floor(h * top), _floor(h * bottom), _floor(w * left), _floor(w * right))

    def to_params(self) -> dict[str, Any]:
        d = asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> HsvConfig:
        known = set(cls.__dataclass_fields__)
        kw: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in params.items() if k in known}
        return cls(**kw).validate()


def _floor(x: float) -> int:
    return int(math.floor(x + 1e-9))


PRESETS: dict[str, HsvConfig] = {
    "grass": HsvConfig(lower=(28, 50, 0), upper=(86, 255, 255)),
    "sunny": HsvConfig(lower=(0, 0, 100), upper=(179, 255, 255)),
}


def preset(name: str, **overrides: Any) -> HsvConfig:
    """A preset with some fields replaced (None values are ignored)."""
    if name not in PRESETS:
        raise LabelInputError(f"unknown preset {name!r}", field="preset", hint=f"one of {', '.join(PRESETS)}")
    changes = {k: v for k, v in overrides.items() if v is not None}
    return replace(PRESETS[name], **changes).validate()


def uses_reduced_decode(config: HsvConfig, src_size: tuple[int, int]) -> bool:
    """Whether ``config`` decodes JPEGs of ``src_size`` (w, h) with libjpeg's DCT scaling (first)."""
    if config.decode == "full" or images.best_reduction(src_size, config.size) == 1:
        return False
    if config.decode == "reduced":
        return True
    return config.interpolation == "area" and config.output == "binary"


def decode_used(config: HsvConfig, src_size: tuple[int, int]) -> str:
    """``full``, ``reduced 1/F`` or ``reduced 1/F, full near the threshold`` (for meta.json and reports)."""
    if not uses_reduced_decode(config, src_size):
        return "full"
    text = f"reduced 1/{images.best_reduction(src_size, config.size)}"
    return text + ", full near the threshold" if config.decode == "auto" else text


# ---------------------------------------------------------------------------------------------- labelling


def _imread_flag(factor: int) -> int:
    return {
        1: cv2.IMREAD_COLOR,
        2: cv2.IMREAD_REDUCED_COLOR_2,
        4: cv2.IMREAD_REDUCED_COLOR_4,
        8: cv2.IMREAD_REDUCED_COLOR_8,
    }[factor]


class _Detector:
    """The per-frame work, with everything that does not depend on the frame computed once."""

    def __init__(self, config: HsvConfig, src_size: tuple[int, int]) -> None:
        self.config = config
        w, h = config.size
        self.size = (w, h)
        self.flag = images.INTERPOLATIONS[config.interpolation]
        reduced = uses_reduced_decode(config, src_size)
        self.first_flag = _imread_flag(images.best_reduction(src_size, self.size) if reduced else 1)
        self.verify = reduced and config.decode == "auto"
        self.r0, self.r1, self.c0, self.c1 = config.region_pixels()
        self.lower = np.array(config.lower, dtype=np.uint8)
        self.upper = np.array(config.upper, dtype=np.uint8)
        self.region_size = (self.r1 - self.r0) * (self.c1 - self.c0)
        self.threshold = config.fraction * self.region_size
        self.margin = config.verify_margin * self.region_size
        self.verified = 0
        """Frames decoded a second time at full size."""

    def _count(self, jpeg: bytes, imread_flag: int) -> int:
        img = cv2.imdecode(np.frombuffer(jpeg, dtype=np.uint8), imread_flag)
        if img is None:
            raise ValueError("image bytes do not decode")
        if (img.shape[1], img.shape[0]) != self.size:
            img = cv2.resize(img, self.size, interpolation=self.flag)
        # Only the region's pixels are converted: HSV is per pixel, so this equals converting the whole image.
        region = np.ascontiguousarray(img[self.r0 : self.r1, self.c0 : self.c1])
        hsv = cv2.cvtColor(region, cv2.COLOR_BGR2HSV)
        return int(cv2.countNonZero(cv2.inRange(hsv, self.lower, self.upper)))

    def in_range_count(self, jpeg: bytes) -> int:
        count = self._count(jpeg, self.first_flag)
        if self.verify and abs(count - self.threshold) <= self.margin:
            self.verified += 1
            count = self._count(jpeg, cv2.IMREAD_COLOR)
        return count


def in_range_counts(jpegs: Iterable[bytes], config: HsvConfig, src_size: tuple[int, int]) -> NDArray[np.int64]:
    """Number of in-range region pixels of each JPEG."""
    det = _Detector(config, src_size)
    return np.array([det.in_range_count(j) for j in jpegs], dtype=np.int64)


def label_jpegs(jpegs: Sequence[bytes], config: HsvConfig, src_size: tuple[int, int]) -> NDArray[np.float32]:
    """The label of each JPEG: 0/1 (``binary``) or the in-range fraction (``fraction``)."""
    det = _Detector(config, src_size)
    counts = np.array([det.in_range_count(j) for j in jpegs], dtype=np.int64)
    return values_from_counts(counts, det.region_size, config)


def values_from_counts(counts: NDArray[np.int64], region_size: int, config: HsvConfig) -> NDArray[np.float32]:
    if config.output == "fraction":
        return (counts / region_size).astype(np.float32)
    return (counts > config.fraction * region_size).astype(np.float32)


def label_image(bgr: NDArray[np.uint8], config: HsvConfig) -> float:
    """Label of one decoded BGR image (any size; it is resized to the working size here)."""
    img: np.ndarray = bgr
    if (img.shape[1], img.shape[0]) != tuple(config.size):
        img = cv2.resize(img, tuple(config.size), interpolation=images.INTERPOLATIONS[config.interpolation])
    r0, r1, c0, c1 = config.region_pixels()
    hsv = cv2.cvtColor(np.ascontiguousarray(img[r0:r1, c0:c1]), cv2.COLOR_BGR2HSV)
    count = int(cv2.countNonZero(cv2.inRange(hsv, np.array(config.lower, np.uint8), np.array(config.upper, np.uint8))))
    return float(values_from_counts(np.array([count]), (r1 - r0) * (c1 - c0), config)[0])


def label_shard(dataset_path: str, shard: int, params: dict[str, Any], rows: tuple[int, int] | None = None) -> pa.Table:
    """The label table of one frame shard (or a row range of it): a pure function of (frames, ``params``)."""
    ds = Dataset(dataset_path)
    config = HsvConfig.from_params(params["config"])
    jpegs = read_shard_rows(ds, shard, ["image"], rows).column("image").to_pylist()
    det = _Detector(config, ds.image_size)
    counts = np.empty(len(jpegs), np.int64)
    for k, jpeg in enumerate(jpegs):
        try:
            counts[k] = det.in_range_count(jpeg)
        except ValueError:
            row = int(ds.shard_offsets()[shard]) + (rows[0] if rows else 0) + k
            raise DatasetError(
                f"frame at row {row} does not decode",
                path=ds.shard_path(shard),
                field="image",
                hint="re-convert the source; `revind info --check` validates a dataset",
            ) from None
    values = values_from_counts(counts, det.region_size, config)
    return pa.table({"value": pa.array(values, pa.float32())})


class _BatchLabeler:
    """:func:`label_shard`'s work on a batch of frames (``image``, ``traj_id``, ``step``), for Ray."""

    def __init__(self, dataset_path: str, params: dict[str, Any]) -> None:
        ds = Dataset(dataset_path)
        self.path = dataset_path
        self.config = HsvConfig.from_params(params["config"])
        self.src_size = ds.image_size

    def __call__(self, batch: pa.Table) -> pa.Table:
        det = _Detector(self.config, self.src_size)
        jpegs = batch.column("image").to_pylist()
        counts = np.empty(len(jpegs), np.int64)
        for k, jpeg in enumerate(jpegs):
            try:
                counts[k] = det.in_range_count(jpeg)
            except ValueError:
                traj, step = batch.column("traj_id")[k].as_py(), batch.column("step")[k].as_py()
                raise DatasetError(
                    f"frame ({traj}, step {step}) does not decode",
                    path=self.path,
                    field="image",
                    hint="re-convert the source; `revind info --check` validates a dataset",
                ) from None
        values = values_from_counts(counts, det.region_size, self.config)
        return pa.table({"value": pa.array(values, pa.float32())})


BATCH_JOB = BatchJob(columns=("image",), make=_BatchLabeler)
"""HSV labelling as a batch function (for ``--engine ray``)."""


def job_params(config: HsvConfig) -> dict[str, Any]:
    """The parameters an HSV label set is keyed by (and :func:`label_shard` reads)."""
    return {"labeler": "hsv", "version": VERSION, "config": config.validate().to_params()}


def run_hsv(
    dataset: Dataset,
    name: str,
    config: HsvConfig,
    *,
    workers: int | None = None,
    force: bool = False,
    progress: bool | None = None,
    engine: EngineConfig = LOCAL,
) -> RunResult:
    """Label every frame of ``dataset`` with ``config`` into ``labels/<name>/`` (bulk engine)."""
    params = job_params(config)
    meta = {"labeler": "hsv", "decode_used": decode_used(config, dataset.image_size), "color": "COLOR_BGR2HSV"}
    return run_column_set(
        dataset,
        "labels",
        name,
        label_shard,
        params,
        meta=meta,
        workers=workers,
        force=force,
        progress=progress,
        batch_job=BATCH_JOB,
        engine=engine,
    )


# ------------------------------------------------------------------------------------- decode agreement


def decode_agreement(jpegs: Sequence[bytes], config: HsvConfig, src_size: tuple[int, int]) -> dict[str, Any]:
    """How far reduced-size decoding is from full decoding for ``config``: counts, labels, and ``auto``."""
    full_cfg = replace(config, decode="full", output="binary")
    det_full = _Detector(full_cfg, src_size)
    full = np.array([det_full.in_range_count(j) for j in jpegs], np.int64)
    det_red = _Detector(replace(full_cfg, decode="reduced"), src_size)
    red = np.array([det_red.in_range_count(j) for j in jpegs], np.int64)
    det_auto = _Detector(replace(full_cfg, decode="auto"), src_size)
    auto = np.array([det_auto.in_range_count(j) for j in jpegs], np.int64)
    n = max(1, len(jpegs))
    thr = det_full.threshold
    return {
        "frames": len(jpegs),
        "region_pixels": det_full.region_size,
        "reduction": images.best_reduction(src_size, config.size),
        "max_count_diff": int(np.abs(red - full).max()) if len(jpegs) else 0,
        "max_count_diff_fraction": float(np.abs(red - full).max() / det_full.region_size) if len(jpegs) else 0.0,
        "reduced_label_agreement": float(np.sum((red > thr) == (full > thr)) / n),
        "auto_label_agreement": float(np.sum((auto > thr) == (full > thr)) / n),
        "auto_full_decodes": det_auto.verified,
        "positives_full": int(np.sum(full > thr)),
    }


def _main() -> None:
    import argparse
    import json

    parser = argparse.ArgumentParser(description="agreement of reduced vs full JPEG decoding per preset and size")
    parser.add_argument("dataset")
    parser.add_argument("--sizes", default="64x48,128x96,160x120")
    parser.add_argument("--max-frames", type=int, default=2000)
    args = parser.parse_args()
    ds = Dataset(args.dataset)
    rows = np.linspace(0, ds.num_frames - 1, min(ds.num_frames, args.max_frames)).astype(int)
    jpegs = ds.read_images(np.unique(rows))
    for size_text in args.sizes.split(","):
        w, h = (int(v) for v in size_text.split("x"))
        for name in PRESETS:
            result = decode_agreement(jpegs, preset(name, size=(w, h)), ds.image_size)
            print(json.dumps({"preset": name, "size": size_text, **result}))


if __name__ == "__main__":
    _main()
