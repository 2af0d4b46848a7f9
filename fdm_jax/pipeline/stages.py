"""Resumable stages: each runs unless its output is complete, and records the commit it ran at.

OUT/stages.json holds, per stage, the wall-clock seconds of the sitting that completed it and the commit of
the code that ran it. A stage runs only from a clean checkout (tracked files equal to the commit), so that
the commit says exactly what code produced a result; `allow_dirty` runs it anyway and marks the commit
"+dirty", which the results page then states.
"""

from __future__ import annotations

import json
import pathlib
import time
from collections.abc import Callable

from fdm_jax.io import write_json_atomic
from fdm_jax.provenance import checkout_commit

class DirtyCheckoutError(RuntimeError):
    pass


class SealedError(RuntimeError):
    """A stage that chooses something would run after the reporting sets were scored."""


class Stages:
    """The stage log of one pipeline output (module docstring).

    path: OUT/stages.json. allow_dirty: run stages from a checkout with uncommitted changes. commit: the
    code's commit (default: the checkout's, read once), given by tests.
    """

    def __init__(self, path: pathlib.Path, allow_dirty: bool = False, commit: str | None = None):
        self.path = pathlib.Path(path)
        self.allow_dirty = allow_dirty
        self.commit = checkout_commit() if commit is None else commit
        self.log: dict[str, dict] = json.loads(self.path.read_text()) if self.path.exists() else {}
        self.current: str | None = None
        """The stage running now (None between stages): what a guard reads."""
        self.sealed: str | None = None
        """Set (to the reason) while no stage may run that is not complete yet."""

    def run(self, name: str, done: bool, fn: Callable[[], object]) -> None:
        """Runs fn() as stage `name` unless `done`; records its seconds and commit when it completes."""
        if done:
            return
        if self.sealed is not None:
            raise SealedError(f"stage {name!r} is not complete, but {self.sealed}")
        if self.commit.endswith("+dirty") and not self.allow_dirty:
            raise DirtyCheckoutError(
                f"stage {name!r} would run from a checkout with uncommitted changes ({self.commit}): commit them "
                "so the results name the code that made them, or pass --allow-dirty (the page then says so)")
        started = time.perf_counter()
        self.current = name
        try:
            fn()
        finally:
            self.current = None
        self.log[name] = {"seconds": round(time.perf_counter() - started, 1), "commit": self.commit}
        self.path.parent.mkdir(parents=True, exist_ok=True)
        write_json_atomic(self.path, self.log)

    def completed(self, name: str) -> bool:
        """Whether stage `name` ran to its end: for a stage that may end without an output (a failure threshold
        a validation set without failures cannot fit), whose output cannot say it."""
        return name in self.log

    def commits(self) -> list[str]:
        """Every commit that ran a stage, in the order stages completed."""
        return list(dict.fromkeys(entry["commit"] for entry in self.log.values()))

    def dirty(self) -> bool:
        return any(c.endswith("+dirty") for c in self.commits())
