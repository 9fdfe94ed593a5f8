"""Atomic artifact I/O in open formats (JSON, Parquet, NPZ without pickle).

Every writer goes through a temporary file in the destination folder followed by
:func:`os.replace`, so a reader (or a Snakemake rerun after a crash) never sees a partial file.
"""

from __future__ import annotations

import glob
import json
import math
import os
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "atomic_path", "read_json", "to_jsonable", "write_atomic", "write_json_atomic",
    "write_npz_atomic",
]


_PART = ".part-"  # temporary files are ``.<name>.part-<random><suffix>`` beside ``<name>``


def _stale_parts(path: Path, suffix: str) -> list[Path]:
    """Temporary files of earlier writers of ``path`` that never reached their rename."""
    prefix = f".{path.name}{_PART}"
    return [p for p in path.parent.glob(f"{glob.escape(prefix)}*")
            if p.name.endswith(suffix) and len(p.name) > len(prefix) + len(suffix)]


@contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` if the block succeeds.

    A writer killed before its rename (SIGKILL, a node lost) leaves its temporary file behind;
    the next writer of the same ``path`` removes it first. An artifact has one writer at a time
    (Snakemake runs one job per output), so such a file is never a live writer's.
    """
    path = Path(path)
    suffix = suffix or path.suffix
    path.parent.mkdir(parents=True, exist_ok=True)
    for stale in _stale_parts(path, suffix):
        stale.unlink(missing_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}{_PART}", suffix=suffix, dir=path.parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; artifacts get the usual mode
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def to_jsonable(obj: Any) -> Any:
    """Convert NumPy scalars/arrays (recursively) to JSON types; non-finite floats to None."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        value = float(obj)
        return value if math.isfinite(value) else None
    return obj


def write_json_atomic(path: str | os.PathLike, obj: Any) -> None:
    """Write ``obj`` as indented JSON, atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(to_jsonable(obj), indent=2, allow_nan=False) + "\n")


def read_json(path: str | os.PathLike) -> Any:
    """Read a JSON artifact; a missing or malformed file raises a one-line ValueError."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: file not found") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None


def write_atomic(path: str | os.PathLike, writer: Callable[[Path], None]) -> None:
    """Call ``writer(tmp_path)`` and move the result onto ``path`` atomically."""
    with atomic_path(path) as tmp:
        writer(tmp)


def write_npz_atomic(path: str | os.PathLike, **arrays: np.ndarray) -> None:
    """Write numeric arrays to an ``.npz`` (never object arrays: loading needs no pickle)."""
    for key, value in arrays.items():
        if np.asarray(value).dtype == object:
            raise ValueError(f"{path}: array {key!r} has dtype object; refusing to pickle")

    def _write(tmp: Path) -> None:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)

    write_atomic(path, _write)
