"""Batches made ahead of the learner in a background thread."""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from typing import Any

from planner.iql.learner import TorchBatch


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
