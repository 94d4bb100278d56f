"""The classifier labeler's hyperparameters (no heavy imports: the command line reads its defaults)."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any


@dataclass(frozen=True)
class ClassifierConfig:
    """Hyperparameters of :func:`~labelers.classifier.labeler.run_classifier`.

    size: working image (width, height) the frames are decoded to (reduced JPEG decode + area resize).
    epochs, batch_size, lr, weight_decay: Adam training on the training trajectories' labelled frames.
    holdout: fraction of the labelled trajectories held out for the stored accuracy / F1.
    augment: random horizontal flips and brightness/contrast jitter during training.
    seed: seeds the split, the initialisation and the batches.
    threads: torch CPU threads for training (None: torch's default).
    min_labelled: fewest labelled frames accepted.
    """

    size: tuple[int, int] = (64, 48)
    epochs: int = 12
    batch_size: int = 64
    lr: float = 2e-3
    weight_decay: float = 1e-4
    holdout: float = 0.2
    augment: bool = True
    seed: int = 0
    threads: int | None = None
    min_labelled: int = 20

    def to_params(self) -> dict[str, Any]:
        d = asdict(self)
        d["size"] = list(self.size)
        d.pop("threads")  # the thread count changes speed, not the model (kept out of the set's key)
        return d
