"""The job server (ccmpc.jobserver): a script that hands itself to it behaves as the same
script run by a fresh ``python`` (its output, error output, traceback, exit status, working
directory, arguments, umask), and runs as a fresh process whenever a fork could differ from one.
Checked against the same script with ``CCMPC_JOBSERVER=off``, in the same test."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import ccmpc
from ccmpc import jobserver

ENV: dict = {}
SCRIPT = textwrap.dedent('''\
    """A job script: its first statement hands it to the server."""
    from ccmpc import jobserver

    jobserver.delegate()

    import json  # noqa: E402
    import os  # noqa: E402
    import signal  # noqa: E402
    import sys  # noqa: E402
    import time  # noqa: E402

    import preloaded  # noqa: E402

    print(json.dumps({"ppid": os.getppid(), "pid": os.getpid(), "cwd": os.getcwd(),
                      "argv": sys.argv[1:], "name": __name__, "file": __file__,
                      "umask": os.umask(0), "value": preloaded.VALUE}), flush=True)
    print("on stderr", file=sys.stderr)
    action = sys.argv[1]
    if action == "exit3":
        sys.exit(3)
    if action == "message":
        sys.exit("a message")
    if action == "raise":
        raise RuntimeError("boom")
    if action == "signal":
        os.kill(os.getpid(), signal.SIGTERM)
    if action == "interrupt":
        raise KeyboardInterrupt
    if action == "sleep":
        time.sleep(120)
    ''')


def _start(tmp_path: Path, monkeypatch, preloaded: str) -> tuple:
    """A job server started as the Snakefile starts one, preloading a module of this test's
    (``preloaded``, with the source given, on ``PYTHONPATH`` for the server and its clients
    alike): ``(script, server process, log)``."""
    lib = tmp_path / "lib"
    lib.mkdir()
    (lib / "preloaded.py").write_text(preloaded)
    script = tmp_path / "job.py"
    script.write_text(SCRIPT)
    monkeypatch.setenv("PYTHONPATH", str(lib))
    monkeypatch.delenv(jobserver.SWITCH_ENV, raising=False)
    log = tmp_path / "server.log"
    assert jobserver.start([script], log)
    return script, jobserver._started[0], log


@pytest.fixture
def server(tmp_path, monkeypatch):
    """A started job server (:func:`_start`), ready."""
    script, proc, log = _start(tmp_path, monkeypatch, "VALUE = 1\n")
    global ENV  # the jobs' environment: the server's (as Snakemake's jobs have it)
    ENV = jobserver._server_env(os.environ)
    deadline = time.monotonic() + 60
    while "ready" not in log.read_text():  # a job before that waits for the imports
        assert proc.poll() is None and time.monotonic() < deadline, log.read_text()
        time.sleep(0.05)
    try:
        yield script, proc, log
    finally:
        jobserver.stop()
    assert proc.returncode == 0, log.read_text()


def _run(script: Path, *args: str, env: dict | None = None, served: bool = True,
         cwd: Path | None = None) -> subprocess.CompletedProcess:
    env = dict(ENV if env is None else env)
    if not served:
        env[jobserver.SWITCH_ENV] = "off"
    return subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True,
                          env=env, cwd=cwd or script.parent, timeout=120)


def _facts(proc: subprocess.CompletedProcess) -> dict:
    return json.loads(proc.stdout.splitlines()[0])


@pytest.mark.parametrize("action", ["ok", "exit3", "message", "raise", "signal", "interrupt"])
def test_a_served_job_is_the_fresh_process_it_replaces(server, action, tmp_path):
    script, proc, _ = server
    served = _run(script, action, cwd=tmp_path)
    fresh = _run(script, action, served=False, cwd=tmp_path)
    assert _facts(served)["ppid"] == proc.pid  # a child of the server
    assert _facts(fresh)["ppid"] == os.getpid()  # a process of its own
    assert served.returncode == fresh.returncode
    assert served.returncode == {"ok": 0, "exit3": 3, "message": 1, "raise": 1,
                                 "signal": -signal.SIGTERM, "interrupt": -signal.SIGINT}[action]
    drop = ("ppid", "pid")
    assert ({k: v for k, v in _facts(served).items() if k not in drop}
            == {k: v for k, v in _facts(fresh).items() if k not in drop})
    assert _facts(served)["name"] == "__main__" and _facts(served)["cwd"] == str(tmp_path)
    assert served.stdout.splitlines()[1:] == fresh.stdout.splitlines()[1:]
    assert served.stderr == fresh.stderr  # the traceback too: the script's frames, no others
    if action == "raise":
        assert served.stderr.splitlines()[-1] == "RuntimeError: boom"


def _gone(pid: int, timeout: float = 20) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        try:  # a zombie child of the server counts as gone
            with open(f"/proc/{pid}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] == "Z":
                    return True
        except OSError:
            return True
        time.sleep(0.05)
    return False


def _dispositions(ignored: tuple):
    """In the client before it starts: SIGINT to its default (a test worker may ignore it,
    and so would the client), the given signals ignored (as ``nohup`` does SIGHUP)."""
    def preexec():
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        for sig in ignored:
            signal.signal(sig, signal.SIG_IGN)
    return preexec


def _sleeping_client(script: Path, ignored: tuple = ()) -> tuple[subprocess.Popen, int]:
    client = subprocess.Popen([sys.executable, str(script), "sleep"], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, cwd=script.parent, env=ENV,
                              preexec_fn=_dispositions(ignored))
    child = json.loads(client.stdout.readline())["pid"]
    assert child != client.pid
    return client, child


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGKILL])
def test_a_signal_to_the_job_reaches_its_child_and_a_dead_job_takes_its_child(server, sig):
    """Snakemake signals or kills the process it started; the forked child goes with it."""
    client, child = _sleeping_client(server[0])
    try:
        client.send_signal(sig)
        assert client.wait(timeout=30) == -sig
        assert _gone(child), f"the job's child {child} outlived its process"
    finally:
        client.kill()
        client.wait()


def test_a_signal_the_job_ignores_its_child_ignores(server):
    """A job started with SIGHUP and SIGINT ignored (``nohup``, a background job of a
    non-interactive shell) keeps running through them, as a fresh process would."""
    client, child = _sleeping_client(server[0], ignored=(signal.SIGHUP, signal.SIGINT))
    try:
        client.send_signal(signal.SIGHUP)
        os.kill(child, signal.SIGINT)  # sent to the child itself too (a terminal's Ctrl-C)
        time.sleep(1.0)
        assert client.poll() is None and not _gone(child, timeout=0.1)
        client.send_signal(signal.SIGTERM)
        assert client.wait(timeout=30) == -signal.SIGTERM
        assert _gone(child)
    finally:
        client.kill()
        client.wait()


def test_a_job_runs_as_a_fresh_process_where_a_fork_could_differ(server, tmp_path):
    script, proc, log = server
    # another environment (here a variable; a rule's threads or PYTHONPATH alike)
    other = _run(script, "ok", env={**ENV, "SOMETHING_ELSE": "1"})
    assert other.returncode == 0 and _facts(other)["ppid"] == os.getpid()
    assert "environment differs in SOMETHING_ELSE" in log.read_text()
    # the temporary directory Snakemake sets per job is the job's, in a child too
    tmp = _run(script, "ok", env={**ENV, "TMPDIR": str(tmp_path)})
    assert _facts(tmp)["ppid"] == proc.pid
    # a module the server imported changed on disk: refused from then on
    preloaded = Path(os.environ["PYTHONPATH"]) / "preloaded.py"
    preloaded.write_text("VALUE = 22\n")
    changed = _run(script, "ok")
    assert _facts(changed)["ppid"] == os.getpid() and _facts(changed)["value"] == 22
    assert "a module changed on disk" in log.read_text()
    # switched off
    off = _run(script, "ok", served=False)
    assert _facts(off)["ppid"] == os.getpid()


def test_no_server_no_delegation_and_the_server_ends_with_its_starter(server):
    script, proc, _ = server
    name = os.environ[jobserver.SOCKET_ENV]
    jobserver.stop()
    assert proc.returncode == 0 and jobserver.SOCKET_ENV not in os.environ
    # a job that still names the socket runs here
    alone = _run(script, "ok", env={**ENV, jobserver.SOCKET_ENV: name})
    assert alone.returncode == 0 and _facts(alone)["ppid"] == os.getpid()


def test_a_job_sent_while_the_server_imports_waits_and_is_served(tmp_path, monkeypatch):
    """The server listens before its imports: a job that connects meanwhile (a run's first
    jobs) is answered once they are done, in a child of the server, not run beside it."""
    script, proc, log = _start(tmp_path, monkeypatch,
                               "import time\ntime.sleep(3)\nVALUE = 1\n")  # slow imports
    try:
        deadline = time.monotonic() + 60
        while not any(os.environ[jobserver.SOCKET_ENV] in line
                      for line in Path("/proc/net/unix").read_text().splitlines()):
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.01)
        assert "ready" not in log.read_text()  # still importing
        # a job that gave up waiting (its request sent, its end closed) is not run as well
        left = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        left.connect("\0" + os.environ[jobserver.SOCKET_ENV])
        jobserver._send(left, {"script": str(script), "cwd": str(tmp_path),
                               "env": jobserver._server_env(os.environ),
                               "argv": [str(script), "ok"], "path": sys.path, "umask": 0o022,
                               "executable": sys.executable, "version": sys.version,
                               "ccmpc": ccmpc.__file__, "ignored": []}, fds=[0, 1, 2])
        left.close()
        job = _run(script, "ok", env=jobserver._server_env(os.environ))
        assert job.returncode == 0 and _facts(job)["ppid"] == proc.pid, job.stderr
        text = log.read_text()
        assert "ready" in text and "the job left" in text and text.count("job.py in") == 1
    finally:
        jobserver.stop()
    assert proc.returncode == 0, log.read_text()


def test_preload_imports_each_scripts_imports(tmp_path):
    """The server's preload: every module a script imports at its top level, names imported
    from a module not taken for modules; a module that does not import is reported."""
    script = tmp_path / "s.py"
    script.write_text("import json\nfrom ccmpc.geodesic import DEFAULT_DEGREE\n"
                      "import no_such_module_here\n")
    code = ("import sys; from ccmpc import jobserver; "
            f"failed = jobserver.preload([{str(script)!r}]); "
            "print(failed, 'ccmpc.geodesic' in sys.modules, 'snakemake.iocontainers' in "
            "sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120).stdout
    assert out.split() == ["['no_such_module_here']", "True", "True"]
