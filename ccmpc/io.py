"""Durable artifact I/O in open formats (JSON, CSV, Parquet, NPZ without pickle) and checked
loaders whose every error is one line naming the file and the field.

Writers go through a temporary file in the destination folder: written, fsynced, renamed onto
the destination (:func:`os.replace`) and the folder fsynced, so a reader, a Snakemake rerun
after a crash or a machine after a power cut sees the old file or the whole new one, never a
partial one. Readers raise :class:`ArtifactError` (a ``ValueError``),
``<file>: <field>: <what>``; a stage script turns it into its one-line exit with
:func:`one_line_errors`.
"""

from __future__ import annotations

import errno
import glob
import json
import logging
import math
import os
import sys
import tempfile
import time
import zipfile
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "ArtifactError", "STALE_AGE_S", "UMASK", "atomic_path", "check_fields", "one_line_errors",
    "remove_parts",
    "read_csv", "read_json", "read_npz", "read_parquet", "to_jsonable", "write_atomic",
    "write_json_atomic", "write_npz_atomic",
]


_PART = ".part-"  # temporary files are ``.<name>.part-<random><suffix>`` beside ``<name>``

STALE_AGE_S = 86400.0
"""A temporary file of a writer killed before its rename (SIGKILL, a lost node) is removed by a
later writer of the same artifact once it is older than this (one day): far longer than any
artifact takes to write and than the clock skew between machines sharing the file system, so a
live writer's file is never removed, whichever machine or container it runs in."""


def _read_umask() -> int:
    """The process umask: from ``/proc/self/status`` (Linux, leaves it alone), else by setting
    and restoring it (once, at import)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


UMASK = _read_umask()
"""The umask at import: artifacts are created ``0o666 & ~UMASK`` (what ``open`` would give)."""


# ---- durable, atomic writes ------------------------------------------------------------------
def _fsync_path(path: str | os.PathLike, directory: bool = False) -> None:
    """``fsync`` a file, or a folder's entries; a file system that cannot sync a folder
    (EINVAL, ENOTSUP) is left as it is."""
    flags = os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if directory else 0)
    fd = os.open(path, flags)
    try:
        os.fsync(fd)
    except OSError as exc:
        if not directory or exc.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EBADF):
            raise
    finally:
        os.close(fd)


def _make_dirs(folder: Path) -> None:
    """Create ``folder`` and its missing parents, each one's entry synced in its parent."""
    missing = []
    while not folder.exists() and folder != folder.parent:
        missing.append(folder)
        folder = folder.parent
    for sub in reversed(missing):
        try:
            sub.mkdir()
        except FileExistsError:  # another writer made it
            continue
        _fsync_path(sub.parent, directory=True)


def _stale_parts(path: Path, suffix: str) -> list[Path]:
    """Temporary files of earlier writers of ``path`` that never reached their rename."""
    prefix = f".{path.name}{_PART}"
    return [p for p in path.parent.glob(f"{glob.escape(prefix)}*")
            if p.name.endswith(suffix) and len(p.name) > len(prefix) + len(suffix)]


def _remove_stale_parts(path: Path, suffix: str) -> None:
    """Remove the temporary files of ``path`` older than :data:`STALE_AGE_S`."""
    now = time.time()
    for part in _stale_parts(path, suffix):
        try:
            if now - part.lstat().st_mtime > STALE_AGE_S:
                part.unlink()
        except FileNotFoundError:  # another writer removed it
            pass


def remove_parts(paths: Iterable[str | os.PathLike]) -> None:
    """Remove every temporary file a killed writer left beside each of ``paths``, whatever its
    age: for a Snakemake job's own outputs, which the workflow's lock gives to that job alone
    (no live writer can own them). Called first by every stage script."""
    for path in paths:
        path = Path(path)
        for part in _stale_parts(path, ""):  # any suffix a writer gave its temporary file
            part.unlink(missing_ok=True)


@contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path beside ``path``; if the block succeeds, fsync it, rename it onto
    ``path`` and fsync the folder.

    The file is created with the mode ``0o666 & ~UMASK``. A writer killed before its rename
    leaves its temporary file behind; a later writer of the same ``path`` removes it once it is
    older than :data:`STALE_AGE_S`, and a Snakemake job at once (:func:`remove_parts`).
    """
    path = Path(path)
    suffix = suffix or path.suffix
    _make_dirs(path.parent)
    _remove_stale_parts(path, suffix)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}{_PART}", suffix=suffix, dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~UMASK)  # mkstemp creates 0600; artifacts get the usual mode
    finally:
        os.close(fd)
    try:
        yield Path(tmp)
        _fsync_path(tmp)
        os.replace(tmp, path)
        _fsync_path(path.parent, directory=True)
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


# ---- checked loaders -------------------------------------------------------------------------
class ArtifactError(ValueError):
    """A bad artifact, on one line: ``<file>: <field>: <what>`` (``<file>: <what>`` when the
    whole file is unreadable)."""

    def __init__(self, path: str | os.PathLike, field: str, what: str) -> None:
        self.path, self.field = str(path), field
        self.what = " ".join(str(what).split())
        super().__init__(f"{self.path}: {field}: {self.what}" if field
                         else f"{self.path}: {self.what}")


def _first_line(exc: BaseException, limit: int = 160) -> str:
    """An exception's message, first line, shortened (a library's text about a bad file)."""
    lines = str(exc).strip().splitlines()
    text = lines[0] if lines else type(exc).__name__
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _readable(path: Path) -> None:
    if not path.exists():
        raise ArtifactError(path, "", "file not found")
    if not path.is_file():
        raise ArtifactError(path, "", "not a file")


_KIND_TEXT = {str: "a string", int: "an integer", float: "a finite number", bool: "true/false",
              dict: "an object", list: "a list", None: "null"}


def _is_kind(value: Any, kind: Any) -> bool:
    if kind is None:
        return value is None
    if kind is bool or isinstance(value, bool):
        return kind is bool and isinstance(value, bool)
    if kind is float:
        return isinstance(value, (int, float)) and math.isfinite(value)
    if kind is dict:
        return isinstance(value, Mapping)
    return isinstance(value, kind)


def check_fields(obj: Any, source: str | os.PathLike, fields: Mapping[str, Any],
                 prefix: str = "") -> None:
    """Raise :class:`ArtifactError` unless ``obj`` is an object holding each key of ``fields``.

    A key's spec is a kind (``str``, ``int``, ``float``: a finite number, ``bool``, ``dict``,
    ``list``, ``None``: null), a tuple of kinds, or a nested ``fields`` mapping for an object.
    """
    if not isinstance(obj, Mapping):
        raise ArtifactError(source, prefix.rstrip(".") or "(top level)",
                            f"must be an object, got {type(obj).__name__}")
    for key, spec in fields.items():
        name = f"{prefix}{key}"
        if key not in obj:
            raise ArtifactError(source, name, "missing")
        value = obj[key]
        if isinstance(spec, Mapping):
            check_fields(value, source, spec, prefix=f"{name}.")
            continue
        kinds = spec if isinstance(spec, tuple) else (spec,)
        if not any(_is_kind(value, k) for k in kinds):
            want = " or ".join(_KIND_TEXT[k] for k in kinds)
            raise ArtifactError(source, name, f"must be {want}, got {_short(value)}")


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a JSON number")


def read_json(path: str | os.PathLike, fields: Mapping[str, Any] | None = None) -> Any:
    """Read a JSON artifact: it exists, parses (strict JSON: no ``NaN``/``Infinity``) and, with
    ``fields``, holds those keys and types (:func:`check_fields`)."""
    path = Path(path)
    _readable(path)
    try:
        doc = json.loads(path.read_bytes().decode("utf-8"), parse_constant=_no_constant)
    except UnicodeDecodeError:
        raise ArtifactError(path, "", "not valid JSON (not UTF-8 text)") from None
    except json.JSONDecodeError as exc:
        raise ArtifactError(path, "", f"not valid JSON ({exc.msg} at line {exc.lineno})") from None
    except (ValueError, RecursionError) as exc:
        raise ArtifactError(path, "", f"not valid JSON ({_first_line(exc)})") from None
    if fields is not None:
        check_fields(doc, path, fields)
    return doc


def _columns(df: Any, path: Path, columns: Iterable[str]) -> None:
    missing = [c for c in columns if c not in df.columns]
    if missing:
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        raise ArtifactError(path, f"column {missing[0]}", f"missing{more}")


def read_parquet(path: str | os.PathLike, columns: Iterable[str] = ()) -> Any:
    """Read a Parquet artifact into a DataFrame: readable, with the expected ``columns``."""
    import pandas as pd
    import pyarrow as pa

    path = Path(path)
    _readable(path)
    try:
        df = pd.read_parquet(path)
    except (pa.ArrowException, OSError, ValueError, TypeError, KeyError, IndexError) as exc:
        raise ArtifactError(path, "", f"not a readable Parquet file ({_first_line(exc)})") from None
    _columns(df, path, columns)
    return df


def read_csv(path: str | os.PathLike, columns: Iterable[str] = (),
             meta_path: str | os.PathLike | None = None, not_columns: Iterable[str] = (),
             **options: Any) -> tuple[Any, dict]:
    """Read a CSV artifact and its sidecar (default ``<name>.meta.json``): ``(frame, meta)``.

    The sidecar's ``rows`` must equal the CSV's row count and its ``columns`` (less the
    entries ``not_columns``, which describe something else) the CSV's header, in order (a
    truncated or edited file is an error); the file must end with its last line's newline;
    ``columns`` must be present. ``options`` go to :func:`pandas.read_csv`.
    """
    import pandas as pd

    path = Path(path)
    meta_path = Path(meta_path) if meta_path is not None else path.with_suffix(".meta.json")
    meta = read_json(meta_path, {"rows": int, "columns": dict})
    _readable(path)
    raw = path.read_bytes()
    if raw and not raw.endswith(b"\n"):
        raise ArtifactError(path, "", "truncated (the last line has no newline)")
    try:
        df = pd.read_csv(path, **options)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError,
            ValueError) as exc:
        raise ArtifactError(path, "", f"not a readable CSV file ({_first_line(exc)})") from None
    header = [str(c) for c in df.columns]
    skip = set(not_columns)
    listed = [c for c in meta["columns"] if c not in skip]
    if header != listed:
        lost = [c for c in listed if c not in header]
        extra = [c for c in header if c not in listed]
        moved = [h for h, c in zip(header, listed, strict=False) if h != c]
        what = (f"missing (its sidecar {meta_path.name} lists it)" if lost else
                f"not in its sidecar {meta_path.name}" if extra else
                f"out of the order of its sidecar {meta_path.name}")
        raise ArtifactError(path, f"column {(lost or extra or moved)[0]}", what)
    if len(df) != meta["rows"]:
        raise ArtifactError(path, "rows", f"{len(df)} in the file, {meta['rows']} in its "
                            f"sidecar {meta_path.name} (truncated or edited)")
    _columns(df, path, columns)
    return df, meta


def read_npz(path: str | os.PathLike, arrays: Sequence[str] = ()) -> dict[str, np.ndarray]:
    """Read an NPZ artifact without pickle: ``{name: array}``, the expected ``arrays`` present."""
    path = Path(path)
    _readable(path)
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise ArtifactError(path, "", f"not a readable NPZ file ({_first_line(exc)})") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise ArtifactError(path, "", "not an NPZ archive (a single .npy array)")
    out = {}
    with data:
        missing = [a for a in arrays if a not in data.files]
        if missing:
            raise ArtifactError(path, f"array {missing[0]}", "missing")
        for name in data.files:
            try:
                out[name] = data[name]
            except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
                raise ArtifactError(path, f"array {name}", _first_line(exc)) from None
    return out


@contextmanager
def one_line_errors(script: str, log: logging.Logger | None = None) -> Iterator[None]:
    """Stop a stage script on a ``ValueError`` (a bad artifact, config field or solver result)
    with one line on stderr and in its log, ``<script>: <file>: <field>: <what>``, exit status
    1 and no traceback. Other exceptions (bugs) pass with their traceback."""
    try:
        yield
    except ValueError as err:
        line = " ".join(str(err).split()) or type(err).__name__
        if log is not None:
            log.error("%s", line)
        sys.exit(f"{script}: {line}")
