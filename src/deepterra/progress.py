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


class _Lines(_Silent):
    """rich's ``Progress`` calls, written as one line each time a task finishes another whole step (a run, an
    image set, an epoch): a bar redrawn in place shows nothing in a file or a CI log."""

    def __init__(self, stream):
        self.stream, self.tasks, self.t0 = stream, {}, time.perf_counter()

    def add_task(self, description, total=None, step=1, **k):
        """``step``: how much of the task a line stands for (a run; or bytes, a twentieth of a download)."""
        self.tasks[len(self.tasks)] = {
            "description": description,
            "total": total,
            "completed": 0.0,
            "shown": 0,
            "step": step,
        }
        return len(self.tasks) - 1

    def update(self, task, completed=None, advance=None, description=None, **k):
        t = self.tasks[task]
        t["description"] = description or t["description"]
        t["completed"] = completed if completed is not None else t["completed"] + (advance or 0)
        steps = int(t["completed"] / t["step"] + 1e-9)
        if steps > t["shown"]:
            t["shown"] = steps
            done = int(t["completed"] + 1e-9)
            total = f"/{t['total']:g}" if t["total"] else ""
            print(
                f"{t['description']}: {done}{total} done ({time.perf_counter() - self.t0:.0f} s)",
                file=self.stream,
                flush=True,
            )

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
        yield _Lines(sys.stderr)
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
