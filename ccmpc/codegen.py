"""CasADi functions compiled to C once and cached, content-addressed, for every later process.

:func:`compiled` generates C for a small CasADi function evaluated in the closed loop's inner loop
(``Function.generate``), compiles it with the system C compiler (``cc -O1 -shared -fPIC``) into
``<cache>/<name>-<sha256 of the source and flags>.so`` and loads it with ``casadi.external``: any
later job with the same function loads the same library, and a different function never loads a
stale one. Compilation writes a temporary file and renames it, so parallel jobs may race safely.
:class:`Evaluator` evaluates a CasADi function through preallocated NumPy buffers.

Cache directory: ``$CCMPC_CACHE_DIR`` if set, else ``~/.cache/ccmpc/codegen``. ``CCMPC_CODEGEN=0``
skips compilation (the SX functions run as they are, slower), as does a missing C compiler or a
failed compile, with one warning.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import socket
import subprocess
import tempfile
import warnings
from pathlib import Path

import casadi as ca
import numpy as np

__all__ = [
    "Evaluator", "FLAGS", "cache_dir", "compiled", "enabled",
]


FLAGS = ("-O1", "-shared", "-fPIC")
"""``-O1``: half the compile time of ``-O2`` for about 10 % slower code (measured on the
geodesic Newton step of degree 6: 9 s against 18 s, 72 against 64 us for four paths)."""
_warned = False
_loaded: dict[str, ca.Function] = {}


def cache_dir() -> Path:
    """Where compiled libraries live (``$CCMPC_CACHE_DIR`` or ``~/.cache/ccmpc/codegen``)."""
    env = os.environ.get("CCMPC_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "ccmpc" / "codegen"


def enabled() -> bool:
    """Whether compilation is on (``CCMPC_CODEGEN`` not ``0``) and a C compiler exists."""
    return os.environ.get("CCMPC_CODEGEN", "1") != "0" and _compiler() is not None


def _compiler() -> str | None:
    return os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")


def _warn(msg: str) -> None:
    global _warned
    if not _warned:
        warnings.warn(f"ccmpc.codegen: {msg}; using CasADi's SX virtual machine (slower)",
                      RuntimeWarning, stacklevel=3)
        _warned = True


_HOST = socket.gethostname().replace(".", "_")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def _remove_stale_parts(lib: Path) -> None:
    """Remove the half-compiled ``.<lib>.<host>.<pid>.part`` files of dead compilers on this
    host (a job killed by SIGKILL mid-compile); a live compiler's, or another host's (a cache on
    a shared file system), are left alone."""
    prefix = f".{lib.name}.{_HOST}."
    for part in lib.parent.glob(f".{lib.name}.*.part"):
        pid = part.name[len(prefix):-len(".part")] if part.name.startswith(prefix) else ""
        if pid.isdigit() and not _alive(int(pid)):
            part.unlink(missing_ok=True)


def compiled(fun: ca.Function) -> ca.Function:
    """``fun`` compiled to C and loaded from the cache (compiled first if absent).

    Same inputs and outputs as ``fun``. Returns ``fun`` itself when compilation is disabled or
    fails (one warning per process).
    """
    if not enabled():
        if os.environ.get("CCMPC_CODEGEN", "1") != "0":
            _warn("no C compiler found")
        return fun
    name = fun.name()
    with tempfile.TemporaryDirectory(prefix="ccmpc-codegen-") as tmp:
        src = Path(tmp) / f"{name}.c"
        cg = ca.CodeGenerator(src.name, {"with_header": False})
        cg.add(fun)
        cg.generate(tmp + os.sep)
        code = src.read_bytes()
        key = hashlib.sha256(code + " ".join(FLAGS).encode() + ca.__version__.encode())
        lib = cache_dir() / f"{name}-{key.hexdigest()[:24]}.so"
        if str(lib) in _loaded:
            return _loaded[str(lib)]
        if not lib.exists():
            lib.parent.mkdir(parents=True, exist_ok=True)
            _remove_stale_parts(lib)
            part = lib.with_name(f".{lib.name}.{_HOST}.{os.getpid()}.part")
            cmd = [_compiler(), *FLAGS, str(src), "-o", str(part), "-lm"]
            try:
                subprocess.run(cmd, check=True, capture_output=True, timeout=300)
                os.replace(part, lib)
            except (OSError, subprocess.SubprocessError) as exc:
                _warn(f"compiling {name} failed ({exc})")
                return fun
            finally:  # also on Ctrl-C during the compile
                part.unlink(missing_ok=True)
    out = ca.external(name, str(lib))
    _loaded[str(lib)] = out
    return out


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
