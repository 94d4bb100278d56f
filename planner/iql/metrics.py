"""Per-interval averages of the update infos: the rows of ``metrics.csv``."""

from __future__ import annotations

import csv
import io
from pathlib import Path

from datatools.atomic import atomic_write_bytes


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
