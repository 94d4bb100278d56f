"""Place matching against the graph's node images: is the robot where a node's image was recorded?

The cue is the normalized cross-correlation of small grayscale images, maximized over horizontal shifts
(a heading difference moves the scene sideways in the image): ``match_distance`` is ``1 - max NCC``, 0 for
the same view, 2 for a featureless one. :class:`NodeImages` holds the signatures of a graph's node images,
read from the graph's dataset on first use and kept for every later episode on the same graph.
"""

from __future__ import annotations

from typing import Any

import numpy as np

SIGNATURE_SIZE = (80, 60)
"""(w, h) of a signature: the camera image downsampled by area."""
MAX_SHIFT = 16
"""Largest horizontal shift tried, in signature pixels (about 0.35 rad of heading at the demo's camera)."""


def image_signature(image: bytes | bytearray | np.ndarray) -> np.ndarray:
    """A camera image (JPEG bytes, or a decoded BGR uint8 array) as a float32 grayscale signature."""
    import cv2

    if isinstance(image, bytes | bytearray):
        gray = cv2.imdecode(np.frombuffer(bytes(image), np.uint8), cv2.IMREAD_GRAYSCALE)
        if gray is None:
            raise ValueError("image: not a decodable JPEG")
    else:
        arr = np.asarray(image)
        gray = cv2.cvtColor(arr, cv2.COLOR_BGR2GRAY) if arr.ndim == 3 else arr
    return cv2.resize(gray, SIGNATURE_SIZE, interpolation=cv2.INTER_AREA).astype(np.float32)


def match_distance(a: np.ndarray, b: np.ndarray, max_shift: int = MAX_SHIFT) -> float:
    """``1 - max NCC`` between ``a``'s centre (``max_shift`` pixels cut from each side) and ``b`` at every
    horizontal shift of up to ``max_shift`` pixels (zero-mean NCC, OpenCV's ``TM_CCOEFF_NORMED``)."""
    import cv2

    template = np.ascontiguousarray(a[:, max_shift : a.shape[1] - max_shift], dtype=np.float32)
    if float(template.std()) < 1e-3 or float(np.std(b)) < 1e-3:
        return 2.0  # a featureless view matches nothing
    scores = cv2.matchTemplate(np.ascontiguousarray(b, dtype=np.float32), template, cv2.TM_CCOEFF_NORMED)
    scores = scores[np.isfinite(scores)]
    return 1.0 - float(scores.max()) if scores.size else 2.0


_BY_GRAPH: dict[int, tuple[Any, NodeImages | None]] = {}


class NodeImages:
    """Signatures of a graph's node images, loaded on demand by node index and cached.

    ``read_images(rows) -> list[JPEG bytes]`` reads frames by dataset row; ``rows[node]`` is each node's row.
    """

    def __init__(self, read_images: Any, rows: np.ndarray) -> None:
        self._read = read_images
        self.rows = np.asarray(rows, dtype=np.int64)
        self._cache: dict[int, np.ndarray] = {}

    @classmethod
    def of_graph(cls, graph: Any) -> NodeImages | None:
        """The node images of ``graph`` from its dataset (one instance per graph object, so every episode
        on it shares the signatures); None when the dataset is gone."""
        from planner.graph.provenance import graph_dataset

        key = id(graph)
        held = _BY_GRAPH.get(key)
        if held is not None and held[0] is graph:
            return held[1]
        dataset = graph_dataset(graph)
        images = None if dataset is None else cls(dataset.read_images, graph.nodes.column("row").to_numpy())
        _BY_GRAPH.clear()  # the graph of the last call only: a long-lived process does not collect them
        _BY_GRAPH[key] = (graph, images)
        return images

    def signatures(self, nodes: np.ndarray | list[int]) -> list[np.ndarray]:
        want = [int(n) for n in nodes if int(n) not in self._cache]
        if want:
            for n, jpeg in zip(want, self._read(self.rows[want]), strict=True):
                self._cache[n] = image_signature(jpeg)
        return [self._cache[int(n)] for n in nodes]

    def distances(self, image: bytes | bytearray | np.ndarray, nodes: np.ndarray | list[int]) -> np.ndarray:
        """``match_distance`` from ``image`` to each node's image."""
        sig = image_signature(image)
        return np.array([match_distance(sig, s) for s in self.signatures(nodes)], dtype=np.float64)
