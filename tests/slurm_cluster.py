"""A real one-node SLURM cluster on this machine, for tests/test_slurm.py.

Debian's packages (``slurmctld``, ``slurmd``, ``slurm-client``, ``munge``: SLURM 22.05) are
installed with apt when missing (root only), and the three daemons run in the foreground
without systemd: ``munged -F``, ``slurmctld -D``, ``slurmd -D``, with their key, state,
sockets, pid and log files in a temporary folder and free TCP ports. What this needs, and why:

* no ``slurmdbd``: ``sacct`` has no database, so the jobs are followed with ``squeue``
  (profiles/slurm sets ``slurm-status-command: squeue``) and ``MinJobAge`` is an hour, so a
  finished job stays visible to ``squeue -t all``;
* the job's ``srun`` (the plugin's job step) runs with the ``SLURM_*`` variables stripped, so it
  reads only ``/etc/slurm/slurm.conf``: the config is installed there while the cluster runs
  and removed afterwards (an existing file that is not ours is left alone and the cluster is
  not started: :class:`ClusterUnavailable`);
* munge's socket folder must be mode 755 and its key 0600, owned by the user running munged.

Every wait is bounded; the daemons are stopped by pid (SIGTERM, then SIGKILL) whatever happens.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
import signal
import socket
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

PACKAGES = ("slurmctld", "slurmd", "slurm-client", "munge")
PROGRAMS = ("munged", "slurmctld", "slurmd", "sbatch", "squeue", "sinfo", "srun")
SYSTEM_CONF = Path("/etc/slurm/slurm.conf")
MARKER = "# written by ccmpc tests/slurm_cluster.py"
PARTITION = "batch"  # the partition profiles/slurm/config.yaml names
LOCK = Path("/tmp/ccmpc-slurm-test.lock")  # one test cluster at a time on a machine
# The node offers this many CPUs whatever the machine has (SlurmdParameters=config_overrides):
# each job still asks for its rule's threads (1), but up to 8 run at once, so on a 2-core
# machine the study's short jobs overlap SLURM's per-job start-up (two Snakemake processes per
# job) and the plugin's status-check intervals instead of queueing behind them. A test of the
# path, not of throughput.
NODE_CPUS = 8


class ClusterUnavailable(RuntimeError):
    """The cluster cannot be set up here (not root, no apt-get, a foreign slurm.conf)."""


def _run(cmd: list[str], timeout: float, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env,
                          stdin=subprocess.DEVNULL)


def ensure_installed(timeout: float = 900) -> None:
    """Install the SLURM and munge packages with apt when a program is missing (root only)."""
    if all(shutil.which(p) for p in PROGRAMS):
        return
    if os.geteuid() != 0 or shutil.which("apt-get") is None:
        raise ClusterUnavailable(
            "SLURM is not installed and cannot be installed here (needs root and apt-get: "
            f"apt-get install -y {' '.join(PACKAGES)})")
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    deadline = time.monotonic() + timeout
    update = _run(["apt-get", "update", "-qq"], timeout=timeout, env=env)
    if update.returncode != 0:
        raise ClusterUnavailable(f"apt-get update failed: {update.stderr[-1000:]}")
    install = _run(["apt-get", "install", "-y", "-qq", "--no-install-recommends", *PACKAGES],
                   timeout=max(deadline - time.monotonic(), 60), env=env)
    missing = [p for p in PROGRAMS if shutil.which(p) is None]
    if install.returncode != 0 or missing:
        raise ClusterUnavailable(f"apt-get install {' '.join(PACKAGES)} failed "
                                 f"(missing {missing}): {install.stderr[-1000:]}")


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Cluster:
    folder: Path
    conf: Path
    env: dict
    pids: dict[str, int] = field(default_factory=dict)  # daemon name -> pid
    logs: dict[str, Path] = field(default_factory=dict)

    def squeue_all(self) -> str:
        """``squeue -t all``: every job slurmctld still knows (MinJobAge = 1 h)."""
        out = _run(["squeue", "-t", "all", "-h", "-o", "%i|%j|%T|%P"], timeout=30,
                   env=self.env)
        assert out.returncode == 0, out.stderr
        return out.stdout

    def log_tail(self, n: int = 3000) -> str:
        return "\n".join(f"--- {name}\n{path.read_text(errors='replace')[-n:]}"
                         for name, path in self.logs.items() if path.exists())


def _slurm_conf(folder: Path, munge_socket: Path, node_line: str) -> str:
    return "\n".join([
        MARKER + " for a test cluster; removed when the test ends",
        "ClusterName=ccmpctest",
        f"SlurmctldHost={socket.gethostname()}(127.0.0.1)",
        f"SlurmctldPort={_free_port()}",
        f"SlurmdPort={_free_port()}",
        "SlurmUser=root",
        "SlurmdUser=root",
        "AuthType=auth/munge",
        "CredType=cred/munge",
        f"AuthInfo=socket={munge_socket}",
        f"StateSaveLocation={folder / 'state'}",
        f"SlurmdSpoolDir={folder / 'spool'}",
        f"SlurmctldPidFile={folder / 'slurmctld.pid'}",
        f"SlurmdPidFile={folder / 'slurmd.pid'}",
        f"SlurmctldLogFile={folder / 'slurmctld.log'}",
        f"SlurmdLogFile={folder / 'slurmd.log'}",
        "ProctrackType=proctrack/linuxproc",
        "TaskPlugin=task/none",
        "SwitchType=switch/none",
        "MpiDefault=none",
        "SchedulerType=sched/backfill",
        "SelectType=select/cons_tres",
        "SelectTypeParameters=CR_Core_Memory",
        "ReturnToService=2",
        "SlurmdParameters=config_overrides",
        "MinJobAge=3600",
        "JobAcctGatherType=jobacct_gather/none",
        "AccountingStorageType=accounting_storage/none",
        "JobCompType=jobcomp/none",
        "SlurmctldTimeout=30",
        "SlurmdTimeout=60",
        f"{node_line} State=UNKNOWN",
        f"PartitionName={PARTITION} Nodes=ALL Default=YES MaxTime=INFINITE State=UP",
        "",
    ])


def _node_line(timeout: float) -> str:
    """This machine as one node (``slurmd -C``: its name and memory), offering
    :data:`NODE_CPUS` CPUs."""
    out = _run(["slurmd", "-C"], timeout=timeout)
    line = next((ln for ln in out.stdout.splitlines() if ln.startswith("NodeName=")), None)
    if out.returncode != 0 or line is None:
        raise RuntimeError(f"slurmd -C failed: {out.stdout}{out.stderr}")
    fields = dict(f.split("=", 1) for f in line.split())
    cpus = max(NODE_CPUS, int(fields["CPUs"]))
    return f"NodeName={fields['NodeName']} CPUs={cpus} RealMemory={fields['RealMemory']}"


def _stop(proc: subprocess.Popen, timeout: float = 15) -> None:
    """SIGTERM to the daemon's pid, SIGKILL if it is still there after ``timeout``."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=timeout)


@contextlib.contextmanager
def one_node_cluster(folder: Path, start_timeout: float = 120) -> Iterator[Cluster]:
    """Start munged, slurmctld and slurmd on this machine; yield the :class:`Cluster`; stop
    the daemons by pid and remove ``/etc/slurm/slurm.conf`` (ours) however the block ends."""
    if os.geteuid() != 0:
        raise ClusterUnavailable("the test cluster runs its daemons as root (run as root)")
    ensure_installed()
    LOCK.touch(exist_ok=True)
    lock = LOCK.open("w")
    deadline = time.monotonic() + 900
    while True:  # another test cluster on this machine: wait for it, bounded
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            break
        except BlockingIOError:
            if time.monotonic() > deadline:
                raise RuntimeError(f"{LOCK} held by another test cluster for 15 min") from None
            time.sleep(1)
    installed = False
    procs: dict[str, subprocess.Popen] = {}
    pids: dict[str, int] = {}
    try:
        if SYSTEM_CONF.exists() and MARKER not in SYSTEM_CONF.read_text(errors="replace"):
            raise ClusterUnavailable(f"{SYSTEM_CONF} exists and is not the test's: this "
                                     "machine has its own SLURM, the test leaves it alone")
        folder.mkdir(parents=True, exist_ok=True)
        os.chmod(folder, 0o755)
        munge = folder / "munge"
        munge.mkdir(mode=0o755, exist_ok=True)
        os.chmod(munge, 0o755)  # munged refuses a socket folder writable by others
        for sub in ("state", "spool"):
            (folder / sub).mkdir(exist_ok=True)
        key = munge / "munge.key"
        key.write_bytes(os.urandom(1024))
        os.chmod(key, 0o600)
        munge_socket = munge / "munge.socket.2"
        conf = folder / "slurm.conf"
        conf.write_text(_slurm_conf(folder, munge_socket, _node_line(timeout=30)))
        SYSTEM_CONF.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(conf, SYSTEM_CONF)
        installed = True
        env = {k: v for k, v in os.environ.items() if not k.startswith("SLURM_")}
        env["SLURM_CONF"] = str(SYSTEM_CONF)
        cluster = Cluster(folder=folder, conf=SYSTEM_CONF, env=env, pids=pids,
                          logs={"munged": munge / "munged.log",
                                "slurmctld": folder / "slurmctld.log",
                                "slurmd": folder / "slurmd.log"})
        commands = {
            "munged": ["munged", "-F", "--force", f"--socket={munge_socket}",
                       f"--key-file={key}", f"--pid-file={munge / 'munged.pid'}",
                       f"--log-file={munge / 'munged.log'}",
                       f"--seed-file={munge / 'munged.seed'}"],
            "slurmctld": ["slurmctld", "-D", "-i", "-f", str(SYSTEM_CONF)],
            "slurmd": ["slurmd", "-D", "-f", str(SYSTEM_CONF)],
        }
        deadline = time.monotonic() + start_timeout
        for name, cmd in commands.items():
            out = (folder / f"{name}.out").open("w")
            proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env,
                                    stdin=subprocess.DEVNULL, start_new_session=True)
            procs[name] = proc
            pids[name] = proc.pid
            cluster.logs[f"{name} (stdout)"] = folder / f"{name}.out"
            if name == "munged":
                while not munge_socket.exists():
                    if proc.poll() is not None or time.monotonic() > deadline:
                        raise RuntimeError(f"munged did not start:\n{cluster.log_tail()}")
                    time.sleep(0.1)
        while True:  # the node up and idle in the partition
            out = _run(["sinfo", "-h", "-p", PARTITION, "-o", "%T"], timeout=30, env=env)
            if out.returncode == 0 and out.stdout.strip() == "idle":
                break
            dead = [n for n, p in procs.items() if p.poll() is not None]
            if dead or time.monotonic() > deadline:
                raise RuntimeError(f"the cluster did not come up (sinfo: {out.stdout.strip()!r}"
                                   f" {out.stderr.strip()!r}; exited: {dead}):\n"
                                   f"{cluster.log_tail()}")
            time.sleep(0.5)
        yield cluster
    finally:
        for name in ("slurmd", "slurmctld", "munged"):
            if name in procs:
                _stop(procs[name])
        if installed and SYSTEM_CONF.exists() and MARKER in SYSTEM_CONF.read_text(
                errors="replace"):
            SYSTEM_CONF.unlink()
        fcntl.flock(lock, fcntl.LOCK_UN)
        lock.close()
