"""Run the HSV labeler through the bulk engine slowly, so a test can SIGKILL it between shards.

``python -m tests.labelers.slow_labeling DATASET NAME WORKERS``: the same parameters as
``revind label hsv DATASET --preset grass --name NAME``, each shard followed by a pause.
"""

from __future__ import annotations

import sys
import time
from typing import Any

import pyarrow as pa

from datatools.dataset import Dataset
from labelers import hsv
from labelers.engine import run_column_set

PAUSE_S = 0.4


def slow_label_shard(
    dataset_path: str, shard: int, params: dict[str, Any], rows: tuple[int, int] | None = None
) -> pa.Table:
    table = hsv.label_shard(dataset_path, shard, params, rows)
    time.sleep(PAUSE_S)
    return table


def main() -> None:
    path, name, workers = sys.argv[1], sys.argv[2], int(sys.argv[3])
    ds = Dataset(path)
    params = hsv.job_params(hsv.preset("grass"))
    run_column_set(ds, "labels", name, slow_label_shard, params, workers=workers, progress=False)


if __name__ == "__main__":
    main()
