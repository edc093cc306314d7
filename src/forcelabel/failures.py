"""Per-sample failure records.

Every per-sample stage writes exactly one output file. When a sample cannot be
labelled for a reason a rerun cannot fix (a bad mesh, CoACD failing, an unstable
simulation) the stage writes a *failure record* in place of its output, and the
stages after it pass the record on, so that the sample still gets its row in the
samples table, with the stage that failed and why.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from forcelabel.files import save_npz


class StageFailure(Exception):
    """A sample cannot pass ``stage`` for ``reason``; rerunning will not help."""

    def __init__(self, stage: str, reason: str):
        super().__init__(f"{stage}: {reason}")
        self.stage = stage
        self.reason = reason


@dataclass(frozen=True)
class Failure:
    """The failure record of one sample: the stage that failed and why."""

    stage: str
    reason: str


def write_failure(path: str | Path, failure: Failure) -> None:
    """Write ``failure`` as the stage output at ``path`` (an ``.npz``)."""
    save_npz(path, failed_stage=np.array(failure.stage), failed_reason=np.array(failure.reason))


def read_failure(arrays: dict[str, np.ndarray]) -> Failure | None:
    """The failure record held in a stage output's arrays, or None."""
    if "failed_stage" not in arrays:
        return None
    return Failure(str(arrays["failed_stage"]), str(arrays["failed_reason"]))
