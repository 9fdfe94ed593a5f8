"""Job processes forked, not started: a Snakemake run's job scripts run in children of one
server that has already imported what the scripts import.

Every job of the workflow is a ``script:`` that Snakemake runs as a fresh ``python``; before its
first line of work such a process spends about a second importing NumPy, CasADi, pandas, the
Rerun SDK and ``ccmpc``. The Snakefile's ``onstart`` calls :func:`start`: a server process
imports the stage scripts' imports once (:func:`preload`) and listens on a Unix socket of its
own (from before its imports: a job that connects meanwhile waits for them). Each script's
first statement, :func:`delegate`, hands the job to it: the script's process
(the *client*, the one Snakemake started, waits for and may kill) passes its standard streams,
working directory, environment, ``sys.argv``, ``sys.path`` and umask; the server forks a child
that takes them over and runs the same script file (Snakemake's preamble included) as
``__main__``; the child's exit status becomes the client's. Signals the client gets (Ctrl-C,
``SIGTERM``) are passed on to the child; if the client dies the child is killed, and if the
server dies its children are (``PR_SET_PDEATHSIG``).

A job runs in a fresh process instead, the same script from its first line, whenever a fork
could differ from one: no server (another node, another platform, ``CCMPC_JOBSERVER=off``, a
server not yet listening), another interpreter or ``ccmpc``, an environment that differs in any
variable but the temporary directory Snakemake sets per job (``OMP_NUM_THREADS`` of a rule with
other ``threads``, ``PYTHONPATH``), or a module the server imported changed on disk since. The
server ends when the Snakemake process that started it does (its end of a pipe closes) and its
last child has ended. Only the current user can connect (``SO_PEERCRED``, both ways).

A delegated job's ``benchmark:`` file measures the client: its wall time (``s``) is the job's,
its memory and CPU columns are the client's own, not the child's.
"""

from __future__ import annotations

import ast
import atexit
import importlib
import json
import os
import secrets
import selectors
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

SOCKET_ENV = "CCMPC_JOBSERVER_SOCKET"
"""The environment variable naming the server's socket (abstract namespace), set by
:func:`start` for the jobs."""
SWITCH_ENV = "CCMPC_JOBSERVER"
"""``off`` (or ``0``, ``no``, ``false``): no server; every job a fresh process."""
PER_JOB = frozenset({"TMPDIR", "TMP", "TEMP", "TEMPDIR", "_", "SHLVL", "PWD", "OLDPWD", "PS1",
                     "PS2", "PS4"})
"""Variables that may differ between the server and a job, which the child takes over: the
temporary directory Snakemake may set per job (its ``tmpdir`` resource) and what the shell
running the job's command line sets; nothing reads them at import."""
SNAKEMAKE_PRELUDE = ("pickle", "snakemake.iocontainers", "snakemake.logging", "snakemake.shell")
"""What Snakemake's script preamble imports."""
_FORWARDED = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT)
_HEADER = struct.Struct("!I")
_MAX_FDS = 3

_served = False
"""True in a child of the server: :func:`delegate` returns at once."""
_started: tuple | None = None
"""The running server of this (Snakemake) process: (its Popen, our end of its pipe)."""


def enabled() -> bool:
    """Whether jobs may be delegated on this machine and in this environment."""
    off = os.environ.get(SWITCH_ENV, "").strip().lower() in {"off", "0", "no", "false"}
    return sys.platform.startswith("linux") and hasattr(socket, "SO_PEERCRED") and not off


# -- the Snakemake process ---------------------------------------------------------------------

def start(scripts: list[str], log: str | os.PathLike) -> bool:
    """Start the server for this Snakemake process (the Snakefile's ``onstart``): it imports
    ``scripts``' imports and serves their jobs. Jobs see its socket in ``$CCMPC_JOBSERVER_SOCKET``.
    Returns whether it was started (never raises: without it every job is a fresh process)."""
    global _started
    if _started is not None or not enabled():
        return _started is not None
    import ccmpc

    name = f"ccmpc-jobserver-{os.getpid()}-{secrets.token_hex(16)}"
    # the server imports the ccmpc this process imported (the jobs do too: Snakemake puts the
    # workflow's directory on their path), not whatever its working directory would give
    root = Path(ccmpc.__file__).resolve().parent.parent
    read_end, write_end = os.pipe()
    try:
        Path(log).parent.mkdir(parents=True, exist_ok=True)
        with open(log, "w") as out:
            os.environ[SOCKET_ENV] = name
            proc = subprocess.Popen(
                [sys.executable, "-m", "ccmpc.jobserver", name, str(read_end),
                 *(str(Path(p).resolve()) for p in scripts)],
                stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT, cwd=root,
                pass_fds=(read_end,), env=_server_env(os.environ))
    except OSError:
        os.environ.pop(SOCKET_ENV, None)
        os.close(write_end)
        return False
    finally:
        os.close(read_end)
    _started = (proc, write_end)
    atexit.register(stop)
    return True


def stop(timeout: float = 30) -> None:
    """End the server of this process: no new jobs; it exits once its running jobs have
    (waited for here, so that the server's and its jobs' CPU time count as this process's
    children's). Registered with :mod:`atexit` by :func:`start`."""
    global _started
    if _started is None:
        return
    proc, write_end = _started
    _started = None
    os.environ.pop(SOCKET_ENV, None)
    _close(write_end)
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _server_env(env) -> dict:
    """The environment the server imports in: a job's (Snakemake sets the BLAS thread counts
    to a rule's ``threads``, 1 for every rule of this workflow)."""
    threads = {v: "1" for v in ("OMP_NUM_THREADS", "GOTO_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                                "MKL_NUM_THREADS", "VECLIB_MAXIMUM_THREADS",
                                "NUMEXPR_NUM_THREADS")}
    return {**env, **threads}


# -- the job script (client) -------------------------------------------------------------------

def delegate() -> None:
    """Run this job script in a child of the server and exit with its status; return (and let
    the script run here, from its first line) when there is no server or it refuses."""
    name = os.environ.get(SOCKET_ENV)
    if _served or not name or not enabled():
        return
    main = sys.modules.get("__main__")
    script = getattr(main, "__real_file__", None) or getattr(main, "__file__", None)
    if not script:
        return
    conn = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        conn.settimeout(120)  # for the reply: at once, or when the server's imports are done
        conn.connect("\0" + name)
        if _peer_uid(conn) != os.getuid():
            conn.close()
            return
        umask = os.umask(0o022)
        os.umask(umask)
        import ccmpc

        request = {"script": os.path.abspath(script), "cwd": os.getcwd(),
                   "env": dict(os.environ), "argv": sys.argv, "path": sys.path,
                   "umask": umask, "executable": sys.executable, "version": sys.version,
                   "ccmpc": ccmpc.__file__,
                   "ignored": [int(s) for s in _FORWARDED
                               if signal.getsignal(s) is signal.SIG_IGN]}
        _send(conn, request, fds=[0, 1, 2])
        reply = _receive(conn)
    except (OSError, ValueError):
        conn.close()  # a child forked meanwhile sees the end of the connection and dies
        return  # no server (yet), or it went away before it forked: run here
    if reply is None or "pid" not in reply:
        conn.close()
        return  # refused: reply["refused"] says why (the server's log too)
    pid = reply["pid"]
    for sig in _FORWARDED:  # an ignored one stays ignored, here and in the child
        if signal.getsignal(sig) is not signal.SIG_IGN:
            signal.signal(sig, lambda s, _f: _kill(pid, s))
    conn.settimeout(None)
    try:
        done = _receive(conn)
    except (OSError, ValueError):
        done = None
    if done is None or "status" not in done:
        sys.stderr.write(f"ccmpc job server: the job's process ({pid}) ended without an exit "
                         "status (the server was killed?)\n")
        sys.stderr.flush()
        os._exit(1)
    status = int(done["status"])
    if status < 0:  # killed by a signal: so is this process, as a fresh one would have been
        signal.signal(-status, signal.SIG_DFL)
        os.kill(os.getpid(), -status)
    os._exit(status)


def _gone(conn: socket.socket) -> bool:
    """The client closed its end (a job that timed out waiting for the server's imports)."""
    timeout = conn.gettimeout()
    conn.setblocking(False)  # look, do not wait (a timeout socket would wait for data first)
    try:
        return conn.recv(1, socket.MSG_PEEK) == b""
    except BlockingIOError:
        return False  # nothing to read: the client is waiting for its reply
    except OSError:
        return True
    finally:
        conn.settimeout(timeout)


def _kill(pid: int, sig: int) -> None:
    try:
        os.kill(pid, sig)
    except OSError:
        pass


# -- the server --------------------------------------------------------------------------------

def preload(scripts: list[str]) -> list[str]:
    """Import the modules the given scripts import at their top level (and what Snakemake's
    preamble imports); returns those that failed (a job importing one fails on its own)."""
    names = list(SNAKEMAKE_PRELUDE)
    for path in scripts:
        tree = ast.parse(Path(path).read_bytes(), filename=str(path))
        for node in tree.body:
            if isinstance(node, ast.Import):
                names += [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.append(node.module)
                names += [f"{node.module}.{a.name}" for a in node.names]
    failed = []
    for mod in dict.fromkeys(names):
        if mod in sys.modules:
            continue
        try:
            importlib.import_module(mod)
        except ImportError:  # a name imported from a module, not a module of its own
            if mod.rpartition(".")[0] not in sys.modules:
                failed.append(mod)
        except Exception:  # noqa: BLE001 - a script's import that fails fails its job
            failed.append(mod)
    return failed


def _module_files() -> dict[str, tuple]:
    """``{file: (mtime_ns, size, inode)}`` of every imported module with a file."""
    files = {}
    for mod in list(sys.modules.values()):
        path = getattr(mod, "__file__", None)
        if path and path not in files:
            try:
                st = os.stat(path)
            except OSError:
                continue
            files[path] = (st.st_mtime_ns, st.st_size, st.st_ino)
    return files


class _Server:
    def __init__(self, name: str, parent_fd: int, scripts: list[str]):
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the jobs themselves
        # listening before the imports: a run's first jobs wait for them in the backlog (their
        # requests answered once they are done) instead of making the same imports beside them
        self.listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.listener.bind("\0" + name)
        self.listener.listen(64)
        self.failed = preload(scripts)
        self.env = dict(os.environ)
        self.files = _module_files()
        import ccmpc

        self.ccmpc = ccmpc.__file__
        self.children: dict[int, socket.socket] = {}
        self.wake_r, self.wake_w = os.pipe()
        os.set_blocking(self.wake_w, False)
        signal.set_wakeup_fd(self.wake_w)
        signal.signal(signal.SIGCHLD, lambda *_: None)
        self.parent_fd = parent_fd
        self.sel = selectors.DefaultSelector()
        self.sel.register(self.listener, selectors.EVENT_READ, "accept")
        self.sel.register(parent_fd, selectors.EVENT_READ, "parent")
        self.sel.register(self.wake_r, selectors.EVENT_READ, "child")
        print(f"ccmpc job server {os.getpid()}: ready ({len(self.files)} files imported; "
              f"not importable: {self.failed or 'none'})", flush=True)

    def run(self) -> None:
        listening = True
        while listening or self.children:
            for key, _ in self.sel.select():
                if key.data == "accept":
                    self.accept()
                elif key.data == "parent":  # Snakemake has ended: no new jobs
                    self.sel.unregister(self.listener)
                    self.sel.unregister(self.parent_fd)
                    self.listener.close()
                    listening = False
                else:
                    os.read(self.wake_r, 512)
                    self.reap()

    def reap(self) -> None:
        while self.children:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                return
            if pid == 0:
                return
            conn = self.children.pop(pid, None)
            if conn is not None:
                try:
                    _send(conn, {"status": os.waitstatus_to_exitcode(status)})
                except OSError:
                    pass
                conn.close()

    def refusal(self, request: dict) -> str | None:
        """Why this request cannot be served by a fork, or None."""
        if (request.get("executable"), request.get("version")) != (sys.executable,
                                                                   sys.version):
            return "another interpreter"
        if os.path.realpath(request.get("ccmpc") or "") != os.path.realpath(self.ccmpc):
            return f"another ccmpc ({request.get('ccmpc')})"
        env = request.get("env", {})
        differ = sorted(k for k in set(env) | set(self.env)
                        if k not in PER_JOB and env.get(k) != self.env.get(k))
        if differ:
            return f"environment differs in {', '.join(differ[:5])}"
        if _module_files() != self.files:
            return "a module changed on disk"
        return None

    def accept(self) -> None:
        try:
            conn, _ = self.listener.accept()
        except OSError:
            return
        fds: list[int] = []
        try:
            conn.settimeout(10)
            if _peer_uid(conn) != os.getuid():
                raise OSError("another user")
            request, fds = _receive(conn, with_fds=True)
            why = ("no request" if request is None or len(fds) != 3
                   else "threads in the server" if threading.active_count() > 1
                   else "the job left (it waited too long and runs as a fresh process)"
                   if _gone(conn) else self.refusal(request))
            if why:
                print(f"refused {request and request.get('script')}: {why}", flush=True)
                _send(conn, {"refused": why})
                raise OSError(why)
        except (OSError, ValueError):
            for fd in fds:
                os.close(fd)
            conn.close()
            return
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:
            try:
                self.child(conn, request, fds)
            finally:
                os._exit(70)
        for fd in fds:
            os.close(fd)
        self.children[pid] = conn
        print(f"{pid}: {Path(request['script']).name} in {request['cwd']}", flush=True)
        try:
            _send(conn, {"pid": pid})
        except OSError:
            _kill(pid, signal.SIGKILL)

    def child(self, conn: socket.socket, request: dict, fds: list[int]) -> None:
        """In the forked child: become the job's process and run its script; never returns."""
        global _served
        _served = True
        signal.set_wakeup_fd(-1)
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
        for sig in _FORWARDED:  # the client's dispositions, as a fresh process inherits them
            signal.signal(sig, signal.SIG_IGN if int(sig) in request["ignored"]
                          else signal.default_int_handler if sig == signal.SIGINT
                          else signal.SIG_DFL)
        _die_with_parent()
        self.sel.close()
        for fd in (self.wake_r, self.wake_w, self.parent_fd):
            _close(fd)
        self.listener.close()
        for other in self.children.values():
            other.close()
        for target, fd in enumerate(fds):
            os.dup2(fd, target)
            os.close(fd)
        if not os.environ.get("PYTHONUNBUFFERED"):  # buffered as a fresh process's would be
            sys.stdout.reconfigure(line_buffering=os.isatty(1))
        os.chdir(request["cwd"])
        os.environ.clear()
        os.environ.update(request["env"])
        tempfile.tempdir = None  # tempfile.gettempdir() from the job's TMPDIR
        os.umask(request["umask"])
        sys.argv[:] = request["argv"]
        sys.path[:] = request["path"]
        _reseed()
        conn.settimeout(None)
        threading.Thread(target=_exit_with_client, args=(conn,), daemon=True).start()
        status = _run_script(request["script"])
        try:
            atexit._run_exitfuncs()
        finally:
            for stream in (sys.stdout, sys.stderr):
                try:
                    stream.flush()
                except (OSError, ValueError):
                    pass
            if status < 0:
                signal.signal(-status, signal.SIG_DFL)
                os.kill(os.getpid(), -status)
            os._exit(status if status >= 0 else 1)


def _run_script(path: str) -> int:
    """Run ``path`` as ``__main__``, as ``python path`` would; its exit status (minus a signal
    number: the process is to end by that signal, as Python's does after an uncaught
    KeyboardInterrupt)."""
    import runpy

    try:
        runpy.run_path(path, run_name="__main__")
    except SystemExit as exit_:
        code = exit_.code
        if code is None or isinstance(code, int):
            return code or 0
        print(code, file=sys.stderr)
        return 1
    except BaseException as err:  # noqa: BLE001 - reported as the interpreter would
        tb = err.__traceback__
        while tb is not None and tb.tb_frame.f_code.co_filename != path:
            tb = tb.tb_next  # the script's frames, not runpy's and this module's
        err = err.with_traceback(tb or err.__traceback__)  # the hook prints the exception's
        sys.excepthook(type(err), err, err.__traceback__)
        return -signal.SIGINT if isinstance(err, KeyboardInterrupt) else 1
    return 0


def _exit_with_client(conn: socket.socket) -> None:
    """In the child: wait until the client's end of the connection closes (the job's process
    Snakemake watches has died), then die too."""
    try:
        while conn.recv(64):
            pass
    except OSError:
        pass
    os.kill(os.getpid(), signal.SIGKILL)


def _reseed() -> None:
    """A fresh process's random state (the fork copied the server's)."""
    import random

    random.seed()
    np = sys.modules.get("numpy")
    if np is not None:
        np.random.seed()


def _die_with_parent() -> None:
    """``PR_SET_PDEATHSIG``: SIGKILL when the server dies (Linux)."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):
        pass


def _close(fd: int) -> None:
    try:
        os.close(fd)
    except OSError:
        pass


def _peer_uid(conn: socket.socket) -> int:
    creds = conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i"))
    return struct.unpack("3i", creds)[1]


def _send(conn: socket.socket, message: dict, fds: list[int] | None = None) -> None:
    body = json.dumps(message).encode()
    data = _HEADER.pack(len(body)) + body
    if fds:
        socket.send_fds(conn, [data], fds)
    else:
        conn.sendall(data)


def _receive(conn: socket.socket, with_fds: bool = False):
    """One message (``None`` at end of stream); with ``with_fds`` also the descriptors sent
    with it."""
    fds: list[int] = []
    if with_fds:
        data, fds, _, _ = socket.recv_fds(conn, 1 << 20, _MAX_FDS)
    else:
        data = conn.recv(_HEADER.size)
    while 0 < len(data) < _HEADER.size:
        more = conn.recv(_HEADER.size - len(data))
        if not more:
            break
        data += more
    if len(data) < _HEADER.size:
        return (None, fds) if with_fds else None
    (size,) = _HEADER.unpack(data[:_HEADER.size])
    body = data[_HEADER.size:]
    while len(body) < size:
        more = conn.recv(size - len(body))
        if not more:
            raise ValueError("truncated message")
        body += more
    message = json.loads(body[:size])
    return (message, fds) if with_fds else message


def main(argv: list[str]) -> None:
    name, parent_fd, *scripts = argv
    _Server(name, int(parent_fd), scripts).run()


if __name__ == "__main__":  # the server runs in the importable module: one _served flag
    from ccmpc import jobserver

    jobserver.main(sys.argv[1:])
