"""Running totals of a batch and the summary table printed at its end (constant memory)."""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field

from rich.table import Table

from spdpose.batch.types import FrameOutcome


@dataclass
class BatchStats:
    """Counts and sums over the frames of a batch; nothing per frame is kept.

    Attributes:
        done, failed, skipped: frames that succeeded, failed, or were complete already.
        objects: objects per category over the done frames.
        stage_ms, stage_n: sum and count of each stage's time (from ``timings_ms``).
        warnings: warnings in the done frames' documents.
        started, finished: ``time.perf_counter()`` at the first dispatch and at the end.
    """

    done: int = 0
    failed: int = 0
    skipped: int = 0
    objects: Counter = field(default_factory=Counter)
    stage_ms: dict[str, float] = field(default_factory=dict)
    stage_n: dict[str, int] = field(default_factory=dict)
    warnings: int = 0
    started: float = field(default_factory=time.perf_counter)
    finished: float | None = None

    def add(self, outcome: FrameOutcome) -> None:
        """Count a finished frame."""
        if not outcome.ok:
            self.failed += 1
            return
        self.done += 1
        self.objects.update(outcome.categories)
        self.warnings += len(outcome.warnings)
        for stage, ms in (outcome.timings_ms or {}).items():
            self.stage_ms[stage] = self.stage_ms.get(stage, 0.0) + float(ms)
            self.stage_n[stage] = self.stage_n.get(stage, 0) + 1

    @property
    def processed(self) -> int:
        """Frames run in this batch (done + failed)."""
        return self.done + self.failed

    @property
    def wall_s(self) -> float:
        """Seconds from the start to the end (or to now)."""
        end = self.finished if self.finished is not None else time.perf_counter()
        return max(end - self.started, 1e-9)

    @property
    def frames_per_s(self) -> float:
        """Processed frames per second of wall time."""
        return self.processed / self.wall_s

    def stage_means(self) -> dict[str, float]:
        """Mean milliseconds per stage, in first-seen order."""
        return {k: self.stage_ms[k] / self.stage_n[k] for k in self.stage_ms}

    def table(self, title: str = "spdpose batch") -> Table:
        """The summary as a Rich table."""
        table = Table(title=title, show_header=False)
        table.add_column("what")
        table.add_column("value", justify="right")
        table.add_row("frames done", str(self.done))
        table.add_row("frames failed", str(self.failed))
        table.add_row("frames skipped (complete)", str(self.skipped))
        table.add_row("frames/s", f"{self.frames_per_s:.2f}")
        table.add_row("wall time (s)", f"{self.wall_s:.1f}")
        for category, n in sorted(self.objects.items()):
            table.add_row(f"objects: {category}", str(n))
        if self.warnings:
            table.add_row("warnings", str(self.warnings))
        for stage, ms in self.stage_means().items():
            table.add_row(f"mean {stage} (ms)", f"{ms:.1f}")
        return table
