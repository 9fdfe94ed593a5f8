"""CasADi functions compiled to C once, cached on disk, and loaded only when verified.

:func:`compiled` generates C for a small CasADi function evaluated in the closed loop's inner loop
(``Function.generate``), compiles it with the system C compiler (``cc -O1 -shared -fPIC``) in a
private temporary directory and publishes it as ``<cache>/<name>-<key>.so`` beside a sidecar
``<name>-<key>.so.json`` that records the library's SHA-256 and what made it. The key hashes the C
source, the flags, the CasADi version, the platform, the architecture and the compiler (its
command and the first line of its ``--version``): another function, compiler or machine never
loads this library. :class:`Evaluator` evaluates a CasADi function through preallocated NumPy
buffers.

Trust. Every missing level of the cache directory is created 0700. A library is loaded only if
the directory, the library and its sidecar belong to the current user and are not group- or
world-writable, neither file is a symbolic link, and the SHA-256 of the library equals the
sidecar's. The files are opened relative to the directory's descriptor with ``O_NOFOLLOW`` and
checked by ``fstat`` on their own descriptors; the bytes hashed are the bytes read from that
descriptor, and those very bytes are written to a private file (``O_EXCL``, mode 0600, in the
cache directory: a temporary one may be mounted ``noexec``) that is loaded and unlinked, so no
one can swap the library between the check and ``dlopen``. The sidecar names its library, so
renamed pairs are refused too. Residual risk: root, or another process of the same user, can
write the cache and the private file; off Linux (no ``/proc/self/fd``) ``dlopen`` gets the
private file's path, which whoever may rename a parent of the cache directory could redirect.
A directory that others may write is refused: nothing in it is loaded, nothing compiled into
it.

Recovery. A cached library that is refused (another owner, writable by others, a symbolic link,
a missing or different sidecar hash) or does not load is deleted and compiled again, once; when
that fails too, the SX function itself is returned. A new library is loaded by a child process
before this one loads it or publishes it (a broken library, e.g. a truncated one, can kill the
process that maps it with ``SIGBUS``); a cached one is loaded only with the hash recorded then,
so only a file rewritten together with its sidecar by the same user escapes that check. A
compile, its publication and a deletion hold an exclusive ``fcntl.flock`` on ``.<lib>.lock`` in
the cache (best effort: where the file system has no locks, a torn race shows as a hash mismatch
and is compiled again). Temporary ``.part`` files older than :data:`TIMEOUT` are a killed job's
and removed (by age: a pid means nothing across hosts and containers).

Fallbacks. ``$CCMPC_CODEGEN``: ``1`` (default) returns the SX function (CasADi's virtual machine,
slower) with one warning per process when a function cannot be compiled, ``0`` disables
compilation (no warning), ``strict`` raises :class:`CodegenError` instead. Every fallback is
recorded: :func:`fallbacks` for the process, :func:`recording` for a block of code (one
closed-loop run), :func:`record_summary` for a run's summary (``compiled``,
``compiled_reason``).

Cache directory: ``$CCMPC_CACHE_DIR`` if set, else ``~/.cache/ccmpc/codegen``.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import platform
import secrets
import shlex
import shutil
import stat
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import casadi as ca
import numpy as np

__all__ = [
    "FLAGS", "MODES", "TIMEOUT", "CodegenError", "Evaluator", "cache_dir", "compiled", "enabled",
    "fallbacks", "map_shared", "mode", "record_summary", "recording",
]


FLAGS = ("-O1", "-shared", "-fPIC")
"""``-O1``: half the compile time of ``-O2`` for about 10 % slower code (measured on the
geodesic Newton step of degree 6)."""
TIMEOUT = 300.0
"""Seconds a compile may take; a ``.part`` file older than this is a killed job's."""
MODES = ("0", "1", "strict")
"""The values of ``$CCMPC_CODEGEN``: off, on with a fallback, on with fallbacks as errors."""

_warned = False
_loaded: dict[str, ca.Function] = {}  # library path -> its function, verified and loaded
_failed: dict[str, str] = {}  # library path -> why its function fell back (not tried again)
_fallbacks: dict[tuple[str, str], None] = {}  # (function, reason), in order, for the process
_recorders: list[list[dict]] = []  # the open :func:`recording` blocks
_versions: dict[tuple[str, ...], str] = {}  # compiler command -> its --version line


class CodegenError(RuntimeError, ValueError):
    """A function not compiled under ``CCMPC_CODEGEN=strict`` (one line: function, reason).

    A ``ValueError`` too: the environment asks for what it cannot have, so a stage script stops
    with this line and no traceback (:func:`ccmpc.io.one_line_errors`)."""


class _Refused(Exception):
    """A cache directory or library that may not be used; the message says why."""


class _Missing(Exception):
    """No such file in the cache."""


def cache_dir() -> Path:
    """Where compiled libraries live (``$CCMPC_CACHE_DIR`` or ``~/.cache/ccmpc/codegen``)."""
    env = os.environ.get("CCMPC_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "ccmpc" / "codegen"


def mode() -> str:
    """``$CCMPC_CODEGEN`` (one of :data:`MODES`; unset or empty is ``1``).

    Raises ``ValueError`` naming the variable for any other value.
    """
    value = os.environ.get("CCMPC_CODEGEN", "").strip() or "1"
    if value not in MODES:
        raise ValueError(f"CCMPC_CODEGEN: {value!r} is not one of {', '.join(MODES)}")
    return value


def enabled() -> bool:
    """Whether compilation is on (``CCMPC_CODEGEN`` not ``0``) and a C compiler exists."""
    return mode() != "0" and _compiler() is not None


def fallbacks() -> list[dict[str, str]]:
    """Every function of this process returned uncompiled, ``{function, reason}``, in order."""
    return [{"function": f, "reason": r} for f, r in _fallbacks]


@contextmanager
def recording() -> Iterator[list[dict]]:
    """Record the outcome of every :func:`compiled` call in the block.

    Yields a list that receives ``{function, compiled, reason}`` per call (``reason`` ``None``
    when compiled), cache hits of this process included; see :func:`record_summary`.
    """
    record: list[dict] = []
    _recorders.append(record)
    try:
        yield record
    finally:
        _recorders.remove(record)


def record_summary(record: list[dict]) -> dict:
    """A run's ``compiled`` (every function asked for was compiled, and at least one was) and
    ``compiled_reason`` (its fallbacks ``[{function, reason}]``, each once, in order)."""
    failed = {(r["function"], r["reason"]): None for r in record if not r["compiled"]}
    return {"compiled": bool(record) and not failed,
            "compiled_reason": [{"function": f, "reason": r} for f, r in failed]}


def _compiler() -> tuple[str, ...] | None:
    env = shlex.split(os.environ.get("CC", ""))
    if env:
        return tuple(env)
    found = shutil.which("cc") or shutil.which("gcc")
    return (found,) if found else None


def _compiler_version(cc: tuple[str, ...]) -> str:
    """The first line of ``cc --version`` (empty when it gives none), once per process."""
    if cc not in _versions:
        try:
            out = subprocess.run([*cc, "--version"], capture_output=True, text=True,
                                 timeout=60).stdout
        except (OSError, subprocess.SubprocessError):
            out = ""
        _versions[cc] = (out.strip().splitlines() or [""])[0]
    return _versions[cc]


def _key(code: bytes, cc: tuple[str, ...]) -> tuple[str, dict]:
    """The library's key (hex SHA-256) and what it hashes besides the C source."""
    made = {"flags": list(FLAGS), "casadi": ca.__version__, "platform": sys.platform,
            "machine": platform.machine(), "compiler": list(cc),
            "compiler_version": _compiler_version(cc)}
    digest = hashlib.sha256(code + json.dumps(made, sort_keys=True).encode()).hexdigest()
    return digest, made


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    return text if len(text) <= 300 else text[:297] + "..."


def _warn(msg: str) -> None:
    global _warned
    if not _warned:
        warnings.warn(f"ccmpc.codegen: {msg}; using CasADi's SX virtual machine (slower)",
                      RuntimeWarning, stacklevel=4)
        _warned = True


def _note(name: str, reason: str | None) -> None:
    for record in _recorders:
        record.append({"function": name, "compiled": reason is None, "reason": reason})


def _fallback(fun: ca.Function, reason: str) -> ca.Function:
    """``fun`` itself, the fallback recorded (an error under ``CCMPC_CODEGEN=strict``; one
    warning per process unless ``CCMPC_CODEGEN=0``)."""
    name = fun.name()
    _fallbacks[(name, reason)] = None
    _note(name, reason)
    current = mode()
    if current == "strict":
        raise CodegenError(f"ccmpc.codegen: {name} not compiled: {reason} (CCMPC_CODEGEN=strict)")
    if current != "0":  # CCMPC_CODEGEN=0 is asked for: recorded, no warning
        _warn(f"{name} not compiled: {reason}")
    return fun


def compiled(fun: ca.Function) -> ca.Function:
    """``fun`` compiled to C and loaded from the cache (compiled first if absent or refused).

    Same inputs and outputs as ``fun``. Returns ``fun`` itself when compilation is disabled or
    fails (recorded, one warning per process; :class:`CodegenError` under
    ``CCMPC_CODEGEN=strict``). A library is verified once per process.
    """
    name = fun.name()
    if mode() == "0":
        return _fallback(fun, "compilation disabled (CCMPC_CODEGEN=0)")
    cc = _compiler()
    if cc is None:
        return _fallback(fun, "no C compiler found (install cc or set CC)")
    if not name.isidentifier():
        return _fallback(fun, f"{name!r} is not a C identifier")
    lib = None
    try:
        with tempfile.TemporaryDirectory(prefix="ccmpc-codegen-") as tmp:
            cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
            cg.add(fun)
            cg.generate(tmp + os.sep)
            digest, made = _key((Path(tmp) / f"{name}.c").read_bytes(), cc)
            lib = cache_dir() / f"{name}-{digest[:24]}.so"
            if str(lib) in _loaded:
                _note(name, None)
                return _loaded[str(lib)]
            if str(lib) in _failed:
                return _fallback(fun, _failed[str(lib)])
            out = _library(name, lib, Path(tmp), cc, made)
    except _Refused as exc:
        reason = str(exc)
    except OSError as exc:  # a file system error: the library, if any, is left as it is
        reason = f"{exc.filename or cache_dir()}: {exc.strerror or exc}"
    else:
        _loaded[str(lib)] = out
        _note(name, None)
        return out
    if lib is not None:
        _failed[str(lib)] = reason
    return _fallback(fun, reason)


def _library(name: str, lib: Path, tmp: Path, cc: tuple[str, ...], made: dict) -> ca.Function:
    """The cached library verified and loaded, else (under the lock) deleted if refused and
    compiled once. Raises ``_Refused`` when the directory is refused or the compile or load
    fails, ``OSError`` when the file system fails."""
    dpath = lib.parent
    dfd = _open_dir(dpath)
    try:
        try:
            return _load_cached(dfd, dpath, lib.name, name)
        except (_Missing, _Refused):
            pass  # looked at again under the lock: another job may be publishing it
        with _locked(dfd, lib.name):
            _remove_stale_parts(dfd, lib.name)
            try:
                return _load_cached(dfd, dpath, lib.name, name)
            except _Missing:
                pass
            except _Refused as exc:
                warnings.warn(f"ccmpc.codegen: {lib} refused ({exc}); compiling it again",
                              RuntimeWarning, stacklevel=4)
                _discard(dfd, lib.name)
            return _build(name, lib.name, tmp, cc, made, dfd, dpath)
    finally:
        os.close(dfd)


def _untrusted(st: os.stat_result) -> str | None:
    """Why a file or directory with this ``fstat`` may not be trusted, if it may not."""
    if st.st_uid != os.geteuid():
        return f"belongs to uid {st.st_uid}, not to this user (uid {os.geteuid()})"
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return f"is group- or world-writable (mode {stat.S_IMODE(st.st_mode):o})"
    return None


def _make_dirs(path: Path) -> None:
    """Create every missing level of ``path`` with mode 0700."""
    missing = []
    while not os.path.lexists(path) and path != path.parent:
        missing.append(path)
        path = path.parent
    for level in reversed(missing):
        try:
            os.mkdir(level, 0o700)
        except FileExistsError:
            continue  # another job made it: the final directory is checked anyway
        except OSError as exc:
            raise _Refused(f"cannot create the cache directory {level}: {exc.strerror}") from None
        os.chmod(level, 0o700)  # exactly 0700, whatever the umask removed


def _open_dir(path: Path) -> int:
    """A descriptor of the cache directory, created if missing, refused if not trusted."""
    _make_dirs(path)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC)
    except OSError as exc:
        raise _Refused(f"cache directory {path}: {exc.strerror}") from None
    problem = _untrusted(os.fstat(fd))
    if problem:
        os.close(fd)
        raise _Refused(f"cache directory {path} {problem} (chmod 700 it, or set "
                       "CCMPC_CACHE_DIR to a directory of your own)")
    return fd


def _read_trusted(dfd: int, fname: str) -> bytes:
    """The bytes of ``fname`` in the directory ``dfd``: a regular file of this user, not
    writable by others, not a symbolic link (``O_NOFOLLOW``; checked by ``fstat``)."""
    flags = os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC
    try:
        fd = os.open(fname, flags, dir_fd=dfd)
    except FileNotFoundError:
        raise _Missing(fname) from None
    except OSError as exc:
        if exc.errno in (errno.ELOOP, errno.EMLINK):
            raise _Refused(f"{fname} is a symbolic link") from None
        raise _Refused(f"{fname}: {exc.strerror}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise _Refused(f"{fname} is not a regular file")
        problem = _untrusted(st)
        if problem:
            raise _Refused(f"{fname} {problem}")
        with os.fdopen(os.dup(fd), "rb") as fh:
            return fh.read()
    finally:
        os.close(fd)


def _sidecar(lib_name: str) -> str:
    return f"{lib_name}.json"


def _load_cached(dfd: int, dpath: Path, lib_name: str, name: str) -> ca.Function:
    """The cached library loaded if trusted and its SHA-256 is its sidecar's; else
    ``_Missing`` (no library) or ``_Refused`` (why)."""
    data = _read_trusted(dfd, lib_name)
    try:
        doc = json.loads(_read_trusted(dfd, _sidecar(lib_name)))
        want = doc["sha256"]
    except _Missing:
        raise _Refused(f"{lib_name} has no sidecar {_sidecar(lib_name)}") from None
    except (ValueError, TypeError, KeyError):
        raise _Refused(f"{_sidecar(lib_name)} is not a ccmpc.codegen sidecar") from None
    got = hashlib.sha256(data).hexdigest()
    if got != want:
        raise _Refused(f"{lib_name}: SHA-256 {got[:16]} is not its sidecar's {str(want)[:16]}")
    if doc.get("function") != name or doc.get("library") != lib_name:
        raise _Refused(f"{_sidecar(lib_name)} is for {doc.get('library')!r}, not {lib_name!r}")
    return _load_bytes(dfd, dpath, lib_name, name, data)


def _load_bytes(dfd: int, dpath: Path, lib_name: str, name: str, data: bytes,
                probe: bool = False) -> ca.Function:
    """``casadi.external`` of a private copy of ``data`` in the cache directory, unlinked once
    loaded (the cache's file system: a temporary one may be mounted ``noexec``), after a child
    process has loaded it if ``probe``. On Linux the copy is named through the directory's
    descriptor (``/proc/self/fd``), so renaming a parent directory cannot redirect ``dlopen``."""
    part = _part_name(lib_name)
    fd = os.open(part, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC,
                 0o600, dir_fd=dfd)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        if probe:
            _probe(str(dpath / part), lib_name)
        proc = f"/proc/self/fd/{dfd}"
        path = f"{proc}/{part}" if os.path.isdir(proc) else str(dpath / part)
        try:
            return ca.external(name, path)
        except RuntimeError as exc:
            raise _Refused(f"{lib_name} does not load ({_one_line(exc)})") from None
    finally:
        os.unlink(part, dir_fd=dfd)


def _probe(path: str, lib_name: str) -> None:
    """Load ``path`` in a child process first: a broken library (a truncated one) can kill the
    process that maps it (``SIGBUS``). Raises ``_Refused`` if the child fails."""
    code = "import ctypes, sys; ctypes.CDLL(sys.argv[1])"
    try:
        proc = subprocess.run([sys.executable, "-I", "-S", "-c", code, path],
                              capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.SubprocessError) as exc:
        raise _Refused(f"{lib_name}: the trial load failed ({_one_line(exc)})") from None
    if proc.returncode != 0:
        err = proc.stderr.strip().splitlines()
        why = (err[-1] if err else f"killed by signal {-proc.returncode}"
               if proc.returncode < 0 else f"exit status {proc.returncode}")
        raise _Refused(f"{lib_name} does not load in a trial process ({_one_line(why)})")


def _part_name(lib_name: str) -> str:
    """A fresh temporary name beside ``lib_name`` (hidden, ``.part``: removed by age)."""
    return f".{lib_name}.{secrets.token_hex(8)}.part"


def _build(name: str, lib_name: str, tmp: Path, cc: tuple[str, ...], made: dict, dfd: int,
           dpath: Path) -> ca.Function:
    """Compile ``tmp/<name>.c``, load it, then publish it with its sidecar (a library that
    does not load is not published). Raises ``_Refused`` when the compile or the load fails."""
    cmd = [*cc, *FLAGS, f"{name}.c", "-o", f"{name}.so", "-lm"]  # relative: the same bytes
    try:
        subprocess.run(cmd, cwd=tmp, check=True, capture_output=True, text=True,
                       timeout=TIMEOUT)
        data = (tmp / f"{name}.so").read_bytes()
    except subprocess.CalledProcessError as exc:
        err = (exc.stderr or "").strip().splitlines()
        raise _Refused(f"compiling {name} failed (exit status {exc.returncode}"
                       f"{': ' + err[0] if err else ''})") from None
    except (OSError, subprocess.SubprocessError) as exc:
        raise _Refused(f"compiling {name} failed ({_one_line(exc)})") from None
    out = _load_bytes(dfd, dpath, lib_name, name, data, probe=True)
    side = {"function": name, "library": lib_name, "sha256": hashlib.sha256(data).hexdigest(),
            "bytes": len(data), **made}
    try:
        _publish(dfd, [(_sidecar(lib_name), json.dumps(side, indent=1).encode()),
                       (lib_name, data)])
    except OSError as exc:  # compiled and loaded all the same: only not cached
        warnings.warn(f"ccmpc.codegen: {dpath / lib_name} not cached ({exc.strerror})",
                      RuntimeWarning, stacklevel=5)
    return out


def _publish(dfd: int, files: list[tuple[str, bytes]]) -> None:
    """Write each ``(name, bytes)`` to a temporary file, fsync it and rename it, in order (the
    sidecar first: whoever sees the library sees its sidecar), then fsync the directory."""
    for fname, payload in files:
        part = _part_name(fname)
        fd = os.open(part, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC,
                     0o600, dir_fd=dfd)
        try:
            with os.fdopen(fd, "wb") as fh:
                fh.write(payload)
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(part, fname, src_dir_fd=dfd, dst_dir_fd=dfd)
        except BaseException:
            _unlink(dfd, part)
            raise
    try:
        os.fsync(dfd)
    except OSError:
        pass  # a file system that cannot sync a directory: the renames stand


def _unlink(dfd: int, fname: str) -> None:
    try:
        os.unlink(fname, dir_fd=dfd)
    except FileNotFoundError:
        pass


def _discard(dfd: int, lib_name: str) -> None:
    """Delete a refused library and its sidecar (a symbolic link itself, not its target)."""
    _unlink(dfd, lib_name)
    _unlink(dfd, _sidecar(lib_name))


def _remove_stale_parts(dfd: int, lib_name: str) -> None:
    """Remove the ``.<lib>.*.part`` files older than :data:`TIMEOUT` (a job killed while it
    wrote one); younger ones may be another job's, on this host or another."""
    now = time.time()
    prefix = f".{lib_name}."
    for fname in os.listdir(dfd):
        if fname.startswith(prefix) and fname.endswith(".part"):
            try:
                age = now - os.stat(fname, dir_fd=dfd, follow_symlinks=False).st_mtime
            except FileNotFoundError:
                continue
            if age > TIMEOUT:
                _unlink(dfd, fname)


@contextmanager
def _locked(dfd: int, lib_name: str) -> Iterator[None]:
    """An exclusive ``flock`` on ``.<lib>.lock`` (none where the platform or file system has
    no locks, or the directory is read-only)."""
    try:
        import fcntl
        fd = os.open(f".{lib_name}.lock",
                     os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o600, dir_fd=dfd)
    except (ImportError, OSError):
        yield
        return
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
        except OSError:
            pass  # no locks here: a torn race is a hash mismatch, compiled again
        yield
    finally:
        os.close(fd)  # releases the lock


def map_shared(fun: ca.Function, count: int, shared_from: int, name: str) -> ca.Function:
    """``fun`` mapped over ``count`` members (serial), its inputs from ``shared_from`` on the same
    for all (not repeated per member: e.g. a metric's numbers, a box)."""
    return fun.map(name, "serial", count, list(range(shared_from, fun.n_in())), [])


class Evaluator:
    """Low-overhead evaluation of a CasADi Function through preallocated NumPy buffers.

    Uses ``Function.buffer`` (CasADi >= 3.6): each C-order array holds CasADi's column-major
    memory, e.g. a ``(K + 1, n)`` array is the ``n x (K + 1)`` CasADi argument.
    """

    def __init__(self, f: ca.Function, args: list[np.ndarray], res: list[np.ndarray]):
        self.name = f.name()
        self.args = args
        self.res = res
        self._buf, self._trigger = f.buffer()
        for i, a in enumerate(self.args):
            self._buf.set_arg(i, memoryview(a))
        for i, r in enumerate(self.res):
            self._buf.set_res(i, memoryview(r))

    def __call__(self) -> list[np.ndarray]:
        self._trigger()
        return self.res
