"""One rich progress bar for the pipeline and the experiments: a no-op when disabled, transient, on
stderr, so that a run's stdout (tables, JSON) stays clean."""

from __future__ import annotations


class ProgressBar:
    """``with ProgressBar(enabled, total, label) as bar:`` then ``bar.update(...)`` per step.

    ``note`` is a short text column (a rate, the current run); ``elapsed`` shows the time spent,
    else the time remaining.
    """

    def __init__(self, enabled: bool, total: int, label: str, elapsed: bool = False):
        self.enabled, self.total, self.label, self.elapsed = bool(enabled), int(total), label, elapsed
        self._p = None
        self._task = None

    def __enter__(self) -> ProgressBar:
        if self.enabled and self.total > 0:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            clock = TimeElapsedColumn() if self.elapsed else TimeRemainingColumn()
            self._p = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                               TextColumn("{task.fields[note]}"), clock, console=Console(stderr=True),
                               transient=True)
            self._p.__enter__()
            self._task = self._p.add_task(self.label, total=self.total, note="")
        return self

    def update(self, completed: int | None = None, advance: int = 0, note: str | None = None,
               label: str | None = None) -> None:
        """Set the completed count or advance it, and/or change the note or the label."""
        if self._p is None:
            return
        kw = {}
        if completed is not None:
            kw["completed"] = completed
        if advance:
            kw["advance"] = advance
        if note is not None:
            kw["note"] = note
        if label is not None:
            kw["description"] = label
        self._p.update(self._task, **kw)

    def __exit__(self, *exc):
        if self._p is not None:
            self._p.__exit__(*exc)
        return False
