"""Snakemake command lines for the tests without paying Snakemake's imports each time.

A test's ``snakemake ...`` (:func:`study_copy.run_snakemake`) is a child process forked from a
server that has imported Snakemake and the Snakefile's ``ccmpc`` modules once (about 1.5 s of a
3 s dry run). The child runs Snakemake's own entry point, ``snakemake.cli.main(args)``, in the
given directory with the given environment, stdin from ``/dev/null``, stdout and stderr in
files, in a process group of its own (a timeout kills it and the jobs it started); it ends as
the interpreter would (atexit handlers, logging flushed) with Snakemake's exit status. That is
the ``snakemake`` console script's path, exactly; the jobs it starts are ordinary processes.

What a fork shares with the server is only what the server imported before forking: so
:func:`run` uses a server only when that cannot differ from a fresh start, and the caller runs
a real ``snakemake`` process otherwise. Each environment that changes where Python finds
modules (``PYTHONPATH``, ``PYTHONHOME``, ...: a test's copy of ccmpc) has a server of its own,
started with that environment; and no ``ccmpc`` module a server imported may have changed on
disk since (a test that edits the package; restored, the server serves again). The server's
``sys.path`` is the console script's (its directory first, not ``tests/``).

Protocol: one JSON line per request on stdin ``{"cwd", "args", "env", "timeout"}``, one JSON line
per reply on stdout ``{"returncode", "stdout", "stderr", "timed_out", "cpu"}``.
"""

from __future__ import annotations

import atexit
import hashlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

SNAKEMAKE = str(Path(sys.executable).parent / "snakemake")
PYTHON_ENV = ("PYTHONPATH", "PYTHONHOME", "PYTHONSAFEPATH", "PYTHONNOUSERSITE", "PYTHONUSERBASE",
              "PYTHONSTARTUP", "PYTHONEXECUTABLE", "VIRTUAL_ENV")
"""Variables that change which modules a fresh interpreter would import."""


def warm_provenance() -> None:
    """Each stage script's imports parsed once here (``ccmpc.study.provenance`` keys them by
    content, so a child parses again only a file changed since)."""
    from ccmpc.study import provenance

    for script in sorted((Path(__file__).resolve().parent.parent / "workflow/scripts")
                         .glob("*.py")):
        provenance.modules_of(script)


def _sources() -> dict[str, str]:
    """SHA-256 of every imported ``ccmpc`` module's file, by path."""
    out = {}
    for module in list(sys.modules.values()):
        name, path = getattr(module, "__name__", ""), getattr(module, "__file__", None)
        if name.split(".")[0] == "ccmpc" and path and path.endswith(".py"):
            try:
                out[path] = hashlib.sha256(Path(path).read_bytes()).hexdigest()
            except OSError:
                out[path] = ""
    return out


def _child(req: dict, out: str, err: str) -> None:  # pragma: no cover - runs in the child
    os.setpgid(0, 0)
    os.chdir(req["cwd"])
    os.environ.clear()
    os.environ.update(req["env"])
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    for fd_target, name in ((1, out), (2, err)):
        fd = os.open(name, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        os.dup2(fd, fd_target)
        os.close(fd)
    sys.stdin = open(0, closefd=False)  # noqa: SIM115
    sys.stdout = os.fdopen(1, "w", closefd=False)
    sys.stderr = os.fdopen(2, "w", closefd=False)
    sys.argv = [SNAKEMAKE, *req["args"]]
    import snakemake.workflow
    from snakemake.cli import main

    # the one value Snakemake takes from the directory it was imported in (a class attribute)
    snakemake.workflow.Workflow._rundir = str(Path.cwd().absolute())

    code = 0
    try:
        main(req["args"])
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    except BaseException:  # not handled by Snakemake: shown as Python would show it
        import traceback

        traceback.print_exc()
        code = 1
    try:  # the interpreter's own exit: atexit handlers, then logging
        atexit._run_exitfuncs()
        import logging

        logging.shutdown()
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)


def _serve() -> None:
    sys.path[0] = str(Path(SNAKEMAKE).parent)  # as the console script has it, not tests/
    # what a snakemake command line imports, once (the children inherit it)
    import smart_open  # noqa: F401  (imported when Snakemake opens the Snakefile)
    import snakemake.api  # noqa: F401
    import snakemake.cli
    import snakemake.dag  # noqa: F401
    import snakemake.report  # noqa: F401
    import snakemake.workflow  # noqa: F401

    import ccmpc.report.specs  # noqa: F401  (the Snakefile's imports)
    import ccmpc.study.config  # noqa: F401
    import ccmpc.study.overlay  # noqa: F401
    import ccmpc.study.provenance  # noqa: F401
    import ccmpc.study.runs  # noqa: F401

    snakemake.cli.get_argument_parser()  # loads the plugin registries
    warm_provenance()
    sources = _sources()
    reply = sys.stdout
    sys.stdout = sys.stderr  # nothing but replies on the pipe
    scratch = tempfile.mkdtemp(prefix="snakemake-server-")
    for line in sys.stdin:
        req = json.loads(line)
        if _sources() != sources:
            reply.write(json.dumps({"stale": True}) + "\n")
            reply.flush()
            continue
        out, err = os.path.join(scratch, "out"), os.path.join(scratch, "err")
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:
            _child(req, out, err)
        deadline = time.monotonic() + req["timeout"]
        timed_out = False
        while True:
            done, status, usage = os.wait4(pid, os.WNOHANG)
            if done:
                break
            if time.monotonic() > deadline:
                timed_out = True
                os.killpg(pid, signal.SIGKILL)
                _, status, usage = os.wait4(pid, 0)
                break
            time.sleep(0.01)
        with open(out, errors="replace") as fo, open(err, errors="replace") as fe:
            doc = {"returncode": os.waitstatus_to_exitcode(status), "stdout": fo.read(),
                   "stderr": fe.read(), "timed_out": timed_out,
                   "cpu": usage.ru_utime + usage.ru_stime}
        reply.write(json.dumps(doc) + "\n")
        reply.flush()


class Server:
    """A running server (one per Python environment of a test process, started on first use,
    see :func:`server_for`)."""

    def __init__(self, env: dict[str, str] | None = None) -> None:
        self.env = dict(os.environ if env is None else env)
        self.proc = subprocess.Popen([sys.executable, __file__], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True, bufsize=1, env=self.env)
        self.lock = threading.Lock()
        atexit.register(self.close)

    def request(self, cwd: Path, args: list[str], env: dict[str, str],
                timeout: float) -> dict | None:
        """The reply to one command line; ``None`` if an imported ``ccmpc`` file changed."""
        with self.lock:
            self.proc.stdin.write(json.dumps({"cwd": str(cwd), "args": args, "env": env,
                                              "timeout": timeout}) + "\n")
            self.proc.stdin.flush()
            line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError("the Snakemake server ended")
        doc = json.loads(line)
        return None if doc.get("stale") else doc

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.stdin.close()
            self.proc.wait(timeout=30)


_SERVERS: dict[tuple, Server] = {}
"""The running servers, one per Python environment (the :data:`PYTHON_ENV` values): a scratch
``PYTHONPATH`` (a test's copy of ccmpc) gets a server that imported that copy."""
MAX_SERVERS = 3
"""Servers kept running at once; starting another closes the least recently used."""
cpu_seconds = 0.0
"""CPU seconds of the command lines :func:`run` forked so far (each child with the jobs it
waited for, as ``os.wait4`` counts them): what a fresh process would add to this process's
children's time."""


def _python_env(env: dict[str, str]) -> tuple:
    return tuple(env.get(k) for k in PYTHON_ENV)


def server_for(env: dict[str, str]) -> Server:
    """The server of ``env``'s Python environment, started (with ``env``) if none runs."""
    key = _python_env(env)
    server = _SERVERS.pop(key, None)
    if server is None or server.proc.poll() is not None:
        while len(_SERVERS) >= MAX_SERVERS:
            _SERVERS.pop(next(iter(_SERVERS))).close()
        server = Server(env)
    _SERVERS[key] = server  # the most recently used last
    return server


def run(cwd: Path, args: list[str], env: dict | None, timeout: float
        ) -> subprocess.CompletedProcess | None:
    """``snakemake *args`` in ``cwd`` forked from the server of ``env``'s Python environment
    (:func:`server_for`), as a ``CompletedProcess`` (``subprocess.TimeoutExpired`` after
    ``timeout`` s); ``None`` when a fork could differ from a fresh process (a ``ccmpc`` file
    the server imported has changed, see the module's docstring): the caller then starts
    ``snakemake`` itself."""
    env = dict(os.environ if env is None else env)
    doc = server_for(env).request(Path(cwd).resolve(), list(args), env, timeout)
    if doc is None:
        return None
    global cpu_seconds
    cpu_seconds += doc["cpu"]
    cmd = [SNAKEMAKE, *args]
    if doc["timed_out"]:
        raise subprocess.TimeoutExpired(cmd, timeout, doc["stdout"], doc["stderr"])
    return subprocess.CompletedProcess(cmd, doc["returncode"], doc["stdout"], doc["stderr"])


if __name__ == "__main__":
    _serve()
