"""Progress for long work: a rich bar on a terminal, a line per finished step in a log that is not one, silent
when asked."""

from __future__ import annotations

import sys
import time
from contextlib import contextmanager

from rich.console import Console
from rich.progress import (
    BarColumn,
    DownloadColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
    TransferSpeedColumn,
)


class _Silent:
    def add_task(self, *a, **k):
        return 0

    def update(self, *a, **k):
        pass

    def advance(self, *a, **k):
        pass


MIB = 2**20


class _Lines(_Silent):
    """rich's ``Progress`` calls, written as one line each time a task finishes another whole step (a run, an
    image set, an epoch): a bar redrawn in place shows nothing in a file or a CI log. ``transfer``: the tasks count
    bytes, shown as MiB of MiB, the share and the rate."""

    def __init__(self, stream, transfer: bool = False):
        self.stream, self.transfer, self.tasks, self.t0 = stream, transfer, {}, time.perf_counter()

    def add_task(self, description, total=None, step=1, **k):
        """``step``: how much of the task a line stands for (a run; or bytes, a twentieth of a download)."""
        self.tasks[len(self.tasks)] = {
            "description": description,
            "total": total,
            "completed": 0.0,
            "shown": 0,
            "step": step,
            "start": time.perf_counter(),
        }
        return len(self.tasks) - 1

    def update(self, task, completed=None, advance=None, description=None, **k):
        t = self.tasks[task]
        t["description"] = description or t["description"]
        t["completed"] = completed if completed is not None else t["completed"] + (advance or 0)
        steps = int(t["completed"] / t["step"] + 1e-9)
        if steps > t["shown"]:
            t["shown"] = steps
            print(f"{t['description']}: {self._count(t)}", file=self.stream, flush=True)

    def _count(self, t) -> str:
        now = time.perf_counter()
        done, total = t["completed"], t["total"]
        if self.transfer:
            share = f" ({100 * done / total:.0f} %)" if total else ""
            rate = done / max(now - t["start"], 1e-9) / MIB
            speed = f"{rate:.1f}" if rate < 10 else f"{rate:.0f}"
            return f"{done / MIB:.1f}{f' of {total / MIB:.1f}' if total else ''} MiB{share}, {speed} MiB/s"
        of = f"/{int(total):,}" if total else ""
        return f"{int(done + 1e-9):,}{of} done ({now - self.t0:.0f} s)"

    def advance(self, task, advance=1):
        self.update(task, advance=advance)


@contextmanager
def progress_bar(enabled: bool = True, transfer: bool = False):
    """A rich Progress on stderr where it is a terminal, finished steps as lines where it is not; a no-op object
    when disabled. ``transfer``: the tasks count bytes (shown as sizes and a speed)."""
    if not enabled:
        yield _Silent()
        return
    if not sys.stderr.isatty():
        yield _Lines(sys.stderr, transfer)
        return
    console = Console(file=sys.stderr)
    counts = (DownloadColumn(), TransferSpeedColumn()) if transfer else (MofNCompleteColumn(),)
    with Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        *counts,
        TimeElapsedColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
        console=console,
    ) as bar:
        yield bar
