"""Training curves on disk: one JSON line per record and the same scalars as TensorBoard events.

The fused trainer, each learner service and the evaluator write their curves through this, so a
service run's folder reads like a fused one (`benchmarks/curves.py`, `pounce dashboard`,
`tensorboard --logdir runs/<run>/tensorboard`). Each line is flushed as it is written: a crash
loses at most the line being written. TensorBoard events go through tensorboardX.
"""

from __future__ import annotations

import json
import logging
import math
import pathlib
from typing import Any

log = logging.getLogger("pounce.metrics")


class MetricsLog:
    def __init__(self, jsonl_path: str | pathlib.Path, tensorboard_dir: str | pathlib.Path | None = None):
        self.path = pathlib.Path(jsonl_path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "a")
        self._tb = None
        if tensorboard_dir is not None:
            try:
                from tensorboardX import SummaryWriter
            except ImportError:  # a machine without it (the GPU image): the JSON lines still hold everything
                log.warning("tensorboardX is not installed: no TensorBoard events in %s", tensorboard_dir)
            else:
                self._tb = SummaryWriter(str(tensorboard_dir), flush_secs=10)

    def write(self, row: dict[str, Any], step: int) -> None:
        """Appends `row` (JSON-able values) and logs its finite numbers at `step`."""
        self._file.write(json.dumps(row, allow_nan=True) + "\n")
        self._file.flush()
        if self._tb is not None:
            for name, value in row.items():
                if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
                    self._tb.add_scalar(name, value, step)

    def close(self) -> None:
        self._file.close()
        if self._tb is not None:
            self._tb.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read_jsonl(path: str | pathlib.Path) -> list[dict[str, Any]]:
    """The rows of a metrics file; a torn last line (a crash mid-write) is skipped."""
    rows = []
    for line in pathlib.Path(path).read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows
