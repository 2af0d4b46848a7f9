"""Files: atomic writes (a reader never sees a half-written file) and the command line's path types."""

from __future__ import annotations

import enum
import io
import json
import os
import tempfile
import typing
from pathlib import Path
from typing import Annotated

import tyro

# A flag taking several paths, one per repetition (`--data A --data B`).
Paths = Annotated[tuple[Path, ...], tyro.conf.UseAppendAction]


class Output(enum.Enum):
    """Marks a command line path the command writes; the command line checks it before any work
    (`output_problem`)."""

    FILE = "a file"
    DIRECTORY = "a directory"


OutFile = Annotated[Path, Output.FILE]
OutDir = Annotated[Path, Output.DIRECTORY]


def output_kind(hint) -> Output | None:
    """The `Output` mark of a field's type hint (`OutFile`, `OutDir`, also inside `X | None`), else None."""
    for part in (hint, *typing.get_args(hint)):
        for mark in getattr(part, "__metadata__", ()):
            if isinstance(mark, Output):
                return mark
    return None


def output_problem(path: Path, kind: Output) -> str | None:
    """Why `path` cannot be written as `kind`, or None where it can: the other kind is already there, a
    file stands where a parent directory would be made, or the nearest existing directory is read-only."""
    if path.exists() and path.is_dir() != (kind is Output.DIRECTORY):
        return f"is {'a directory' if path.is_dir() else 'a file'}; give {kind.value} path"
    existing = next(p for p in (path, *path.parents) if p.exists())
    if existing != path and not existing.is_dir():
        return f"cannot be created: {existing} is a file"
    if not os.access(existing, os.W_OK):
        return f"cannot be written: {existing} is not writable"
    return None


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    """Write to a temporary file in the same directory, fsync, then rename over `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        # mkstemp creates the file 0600; give it the mode a plain open() would have.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json_atomic(path: str | Path, obj) -> None:
    """Strict JSON (a NaN or inf is an error, not the bare `NaN` other readers reject), written atomically."""
    write_bytes_atomic(path, (json.dumps(obj, indent=2, sort_keys=True, allow_nan=False) + "\n").encode())


def emit_json(obj, path: str | Path | None = None) -> None:
    """Prints obj as indented strict JSON and, given a path, also writes it there atomically."""
    print(json.dumps(obj, indent=2, allow_nan=False))
    if path:
        write_json_atomic(path, obj)


def png_bytes(fig, dpi: int = 120) -> bytes:
    """A matplotlib figure rendered by the Agg canvas as PNG bytes."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # only where figures are drawn

    FigureCanvasAgg(fig)
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi, bbox_inches="tight")
    return buffer.getvalue()
