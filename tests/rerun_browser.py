"""Helpers for the recording tests (importable: ``from rerun_browser import ...``).

* :func:`quadtank_run`: a made-up closed-loop run of the quadtank's shape (4 levels, 2 pumps),
  with plans, laid out like the closed loop's output (:mod:`ccmpc.simulation`), for
  :func:`ccmpc.report.recording.write_recording`;
* :func:`blueprint_layout` / :func:`outline`: the blueprint stored in an ``.rrd``, read back with
  ``rerun.chunk.RrdReader`` (rerun-sdk 0.41), as views and containers;
* :func:`series_colors`: the line colours of time series in an ``.rrd``;
* :class:`RecordingBrowser` / :func:`check_recording_in_browser`: open an ``.rrd`` in the Rerun
  web viewer that ships with rerun-sdk, in headless Chromium, and check that it shows the
  blueprint's views with the data drawn.

How the browser check decides that the viewer shows the recording
------------------------------------------------------------------
1. ``rerun --serve-web --web-viewer-port 0 --port 0 --bind 127.0.0.1`` (the CLI in the
   ``rerun_cli`` package) serves the web viewer (HTML, JS, Wasm); its log names the port. The
   ``.rrd`` is served by a small HTTP server in this process (with a CORS header), and the page
   opened is ``http://127.0.0.1:<port>/?url=<that .rrd's URL>&renderer=webgl&persist=0``.
2. Chromium runs headless with SwiftShader WebGL2 (:data:`CHROMIUM_FLAGS`), no network beyond
   127.0.0.1 (``--host-resolver-rules``: the viewer's fonts, version check and telemetry do not
   resolve), driven by the DevTools protocol over ``--remote-debugging-pipe`` (standard library
   only: NUL-separated JSON on fds 3 and 4).
3. Until ``timeout``, the check polls the viewer's own state: ``window._handle.viewer_state()``
   (the Viewer Control API's ``GetViewerStateResponse``, protobuf, decoded here by field number:
   the active recording, its timelines, what is still loading, and every view of the active
   blueprint with its class, name and the errors it reports). Loaded means: the expected
   recording is active, has the ``time`` timeline, nothing is loading and every expected view
   name is there, none with an error. A viewer that has loaded all it could and shows no such
   recording (a corrupt file, or one without the blueprint) fails ``grace`` seconds after
   the load ended, not at the timeout, with the viewer's own log (``GetViewerLogs``).
4. A loaded file plays from its start: the time cursor is put at the end of ``time``, paused
   (``SetTimeCursor`` through ``viewer_control``), so that every series and the last plan show.
   Then, for up to ``settle`` seconds, it takes screenshots (``Page.captureScreenshot``) until
   the picture is not blank (most tiles of a grid not uniform) and each expected line colour
   covers enough pixels in the time-series column (left) and the plan column (right); the panel
   titles are the view names the viewer reported in 3 (egui draws them into the canvas: there is
   no DOM text to read).

Every process started (the viewer server, Chromium and its children, each in its own session) is
killed by process group and reaped on exit, also on failure; the temporary HOME, profile and
served files are removed. The viewer's HOME is a temporary directory (the CLI writes its analytics
settings there on first run; the web viewer's telemetry does not resolve).

Timings on the shared 2-core machine (load average 3-7): the app starts 2-3 s after navigation,
the recording is loaded 4-9 s after it, and the first screenshot of the paused viewer takes
1-8 s (SwiftShader draws every frame on the CPU).
"""

from __future__ import annotations

import base64
import contextlib
import fcntl
import http.server
import io
import json
import os
import re
import select
import shutil
import subprocess
import tempfile
import threading
import time
import urllib.parse
import uuid
from collections import defaultdict
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from report_browser import _kill_group, find_chromium

# ----------------------------------------------------------------------------- synthetic run

QUADTANK_PLAN_T = np.array([0.0, 5.0, 25.0, 45.0])  # tau = 5 s x 1, 20 s x 2 (quadtank_quick)


def quadtank_run(steps: int = 40, seed: int = 0) -> tuple[pd.DataFrame, dict, dict]:
    """A quadtank-shaped run (n = 4 levels in cm, m = 2 pump voltages, dt = 5 s): ``steps``
    rows with an input and a plan, then the final state; the target of h1, h2 switches at half
    time. Step 3 is an infeasible solve with the fallback applied (NaN plan).

    Returns ``(trajectory, plans, meta)`` for :func:`ccmpc.report.recording.write_recording`;
    ``meta["process"]`` is :meth:`ccmpc.processes.quadtank.QuadTank.describe`."""
    from ccmpc.processes.quadtank import QuadTank
    from ccmpc.report import recording as record

    rng = np.random.default_rng(seed)
    dt, n, m = 5.0, 4, 2
    t = dt * np.arange(steps + 1)
    first = t < t[-1] / 2
    ref = np.column_stack([np.where(first, 12.0, 10.0), np.where(first, 12.0, 14.0),
                           np.where(first, 2.5, 4.0), np.where(first, 2.0, 1.5)])
    x0 = np.array([8.0, 8.0, 1.0, 1.0])
    decay = np.exp(-t / 40.0)[:, None]
    x = ref + (x0 - ref) * decay
    u = np.column_stack([3.0 + 0.8 * decay[:, 0] + 0.1 * np.sin(t / 7.0),
                         3.2 - 0.5 * decay[:, 0] + 0.1 * np.cos(t / 9.0)])
    u[-1] = np.nan
    status = np.array(["solved"] * steps + ["n/a"], dtype=object)
    status[3], status[5] = "infeasible", "acceptable"
    d = np.linalg.norm(x - ref, axis=1)
    traj = pd.DataFrame({"t": t})
    for i in range(n):
        traj[f"x{i + 1}"], traj[f"ref_x{i + 1}"] = x[:, i], ref[:, i]
    for j in range(m):
        traj[f"u{j + 1}"] = u[:, j]
    traj = traj.assign(status=status, solve_time_s=4e-3 + 1e-3 * rng.random(steps + 1),
                       iterations=np.full(steps + 1, 9), distance=d,
                       envelope=d[0] * np.sqrt(0.9) ** np.arange(steps + 1),
                       slack=np.zeros(steps + 1), fallback=status == "infeasible")
    traj = traj[list(record.required_columns(n, m))]  # exactly the columns, in their order
    grow = (1.0 - np.exp(-QUADTANK_PLAN_T / 40.0))[None, :, None]
    plan_x = x[:steps, None, :] + (ref[:steps, None, :] - x[:steps, None, :]) * grow
    plan_u = np.repeat(u[:steps, None, :], QUADTANK_PLAN_T.size - 1, axis=1)
    plan_u[:, 1:, :] *= 0.97  # the later intervals a little lower: a visible staircase
    plan_x[3], plan_u[3] = np.nan, np.nan
    plans = {"plan_t": QUADTANK_PLAN_T, "plan_x": plan_x, "plan_u": plan_u}
    config = {"plant": {"model": "quadtank", "dt": dt},
              "bounds": {"x": [[0.0, 30.0]] * n, "u": [[0.0, 10.0]] * m}}
    meta = {"run_id": f"quadtank-main-{seed}", "controller": "ccmpc", "beta": 0.1,
            "x_bounds": config["bounds"]["x"], "u_bounds": config["bounds"]["u"],
            "config": config, "process": QuadTank().describe()}
    return traj, plans, meta


# ----------------------------------------------------------------------------- reading an .rrd

CONTAINER_KINDS = {1: "Tabs", 2: "Horizontal", 3: "Vertical", 4: "Grid"}


def _last(values: list) -> Any:
    """The value of the last row of a component column (a list per row)."""
    rows = [v for v in values if v is not None]
    return rows[-1] if rows else None


def blueprint_layout(path: str | os.PathLike) -> dict[str, Any]:
    """The blueprint stored in an ``.rrd``: ``{"root": id, "views": {id: view},
    "containers": {id: container}}``.

    A view: ``class``, ``name``, ``origin``, ``contents`` (queries), ``axis_y`` (ScalarAxis range
    or None), ``bounds`` (VisualBounds2D range or None). A container: ``kind`` (``Tabs``,
    ``Horizontal``, ``Vertical``, ``Grid``), ``name``, ``contents`` (``view/<id>`` /
    ``container/<id>``), ``grid_columns``, ``col_shares``, ``row_shares``."""
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    blueprints = reader.blueprints()
    if len(blueprints) != 1:
        raise AssertionError(f"{path}: {len(blueprints)} blueprints, expected one")
    fields: dict[str, dict[str, Any]] = defaultdict(dict)
    for chunk in reader.stream(store=blueprints[0]):
        entity = chunk.entity_path.strip("/")
        for key, values in chunk.to_record_batch().to_pydict().items():
            if ":" in key and not key.startswith("rerun."):
                fields[entity][key] = _last(values)
    views: dict[str, dict] = {}
    containers: dict[str, dict] = {}
    root = None
    for entity, f in fields.items():
        parts = entity.split("/")
        if entity == "viewport":
            root = str(uuid.UUID(bytes=bytes(f["ViewportBlueprint:root_container"][0])))
        elif parts[0] == "view" and len(parts) == 2:
            sub = {k: v for e, kv in fields.items() if e.startswith(entity + "/")
                   for k, v in kv.items()}
            axis = sub.get("ScalarAxis:range")
            bounds = sub.get("VisualBounds2D:range")
            views[parts[1]] = {
                "class": f["ViewBlueprint:class_identifier"][0],
                "name": (f.get("ViewBlueprint:display_name") or [None])[0],
                "origin": f["ViewBlueprint:space_origin"][0],
                "contents": list(sub.get("ViewContents:query") or []),
                "axis_y": tuple(axis[0]) if axis else None,
                "bounds": bounds[0] if bounds else None,
            }
        elif parts[0] == "container" and len(parts) == 2:
            kind = f["ContainerBlueprint:container_kind"][0]
            containers[parts[1]] = {
                "kind": CONTAINER_KINDS.get(kind, str(kind)),
                "name": (f.get("ContainerBlueprint:display_name") or [None])[0],
                "contents": list(f.get("ContainerBlueprint:contents") or []),
                "grid_columns": (f.get("ContainerBlueprint:grid_columns") or [None])[0],
                "col_shares": f.get("ContainerBlueprint:col_shares"),
                "row_shares": f.get("ContainerBlueprint:row_shares"),
            }
    if root is None:
        raise AssertionError(f"{path}: the blueprint has no viewport")
    return {"root": root, "views": views, "containers": containers}


def outline(layout: dict[str, Any], node: str | None = None) -> Any:
    """The layout as nested ``(kind, name, [children])`` tuples with views as their names."""
    node = node or f"container/{layout['root']}"
    kind, ident = node.split("/", 1)
    if kind == "view":
        return layout["views"][ident]["name"]
    c = layout["containers"][ident]
    return (c["kind"], c["name"], [outline(layout, child) for child in c["contents"]])


def view_by_name(layout: dict[str, Any], name: str) -> dict[str, Any]:
    hits = [v for v in layout["views"].values() if v["name"] == name]
    if len(hits) != 1:
        names = sorted(str(v["name"]) for v in layout["views"].values())
        raise AssertionError(f"{len(hits)} views named {name!r}; have {names}")
    return hits[0]


def series_colors(path: str | os.PathLike, entities: Iterable[str]
                  ) -> dict[str, tuple[int, int, int]]:
    """``entity -> (r, g, b)``: the static ``SeriesLines`` colour of each time series."""
    from rerun.chunk import RrdReader

    wanted = {e.strip("/") for e in entities}
    out: dict[str, tuple[int, int, int]] = {}
    for chunk in RrdReader(path).store().stream():
        entity = chunk.entity_path.strip("/")
        if entity not in wanted:
            continue
        for row in chunk.to_record_batch().to_pydict().get("SeriesLines:colors", []):
            if row:
                rgba = int(row[0])
                out[entity] = ((rgba >> 24) & 255, (rgba >> 16) & 255, (rgba >> 8) & 255)
    missing = wanted - set(out)
    if missing:
        raise AssertionError(f"{path}: no series colour for {sorted(missing)}")
    return out


# ----------------------------------------------------------------------------- protobuf

def _varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = value = 0
    while True:
        byte = buf[i]
        i += 1
        value |= (byte & 0x7F) << shift
        shift += 7
        if byte < 0x80:
            return value, i


def _fields(buf: bytes) -> list[tuple[int, Any]]:
    """The (field number, value) pairs of one protobuf message: ints for varints, bytes for
    length-delimited fields (strings, messages)."""
    out, i = [], 0
    while i < len(buf):
        key, i = _varint(buf, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(buf, i)
        elif wire == 2:
            size, i = _varint(buf, i)
            value, i = buf[i:i + size], i + size
        elif wire == 1:
            value, i = buf[i:i + 8], i + 8
        elif wire == 5:
            value, i = buf[i:i + 4], i + 4
        else:
            raise ValueError(f"protobuf: wire type {wire} not supported")
        out.append((number, value))
    return out


def _str(value: bytes) -> str:
    return value.decode("utf-8", errors="replace")


def _strings(message: bytes, names: tuple[str, ...]) -> dict[str, str]:
    """The string fields 1, 2, ... of ``message`` under ``names`` ("" when absent)."""
    fields = dict(_fields(message))
    return {name: _str(fields.get(i + 1, b"")) for i, name in enumerate(names)}


def decode_viewer_state(buf: bytes) -> dict[str, Any]:
    """A ``GetViewerStateResponse`` (rerun/v1alpha1/viewer_control.proto, rerun 0.41): ``url``
    (1), ``active_store_id`` (2), ``recordings`` (3: store id 1, timelines 2 with their name in
    1.1), ``views`` (5: id 1, class 2, name 3, origin 4, visible 5, reports 6: severity 1,
    summary 2), ``viewer_version`` (6), ``loading`` (7: name 1, status 2). A recording's
    ``timelines`` map each name to the end of its time range (None while it has no data)."""
    state: dict[str, Any] = {"url": "", "active_store_id": None, "recordings": [], "views": [],
                             "viewer_version": None, "loading": []}
    for number, value in _fields(buf):
        if number == 1:
            state["url"] = _str(value)
        elif number == 2:
            state["active_store_id"] = _str(value)
        elif number == 3:
            rec: dict[str, Any] = {"store_id": "", "timelines": {}}
            for n, v in _fields(value):
                if n == 1:
                    rec["store_id"] = _str(v)
                elif n == 2:  # ViewerTimeline: timeline (1: name 1), time_range (3: end 2)
                    tl = dict(_fields(v))
                    name = _str(dict(_fields(tl.get(1, b""))).get(1, b""))
                    end = dict(_fields(tl[3])).get(2, 0) if 3 in tl else None
                    rec["timelines"][name] = end
            state["recordings"].append(rec)
        elif number == 5:
            view: dict[str, Any] = {"id": "", "class": "", "name": "", "origin": "",
                                    "visible": False, "reports": []}
            for n, v in _fields(value):
                if n in (1, 2, 3, 4):
                    view[("id", "class", "name", "origin")[n - 1]] = _str(v)
                elif n == 5:
                    view["visible"] = bool(v)
                elif n == 6:
                    view["reports"].append(_strings(v, ("severity", "summary")))
            state["views"].append(view)
        elif number == 6:
            state["viewer_version"] = _str(value)
        elif number == 7:
            state["loading"].append(_strings(value, ("name", "status")))
    return state


def decode_viewer_logs(buf: bytes) -> list[str]:
    """The entries of a ``ViewerControlResponse`` holding ``get_viewer_logs`` (2), as
    ``LEVEL target: message`` lines."""
    lines = []
    for number, value in _fields(buf):
        if number != 2:
            continue
        for n, entry in _fields(value):
            if n == 1:
                e = dict(_fields(entry))
                lines.append(f"{_str(e.get(2, b''))} {_str(e.get(3, b''))}: "
                             f"{_str(e.get(4, b''))}")
    return lines


# ----------------------------------------------------------------------------- processes

def rerun_cli() -> Path:
    """The ``rerun`` binary of the installed rerun-sdk (``rerun_cli`` package)."""
    import rerun_cli

    exe = Path(rerun_cli.__file__).parent / "rerun"
    if not exe.is_file():
        raise AssertionError(f"rerun-sdk ships no CLI at {exe}")
    return exe


class _Files(http.server.ThreadingHTTPServer):
    """Serves ``routes`` (URL path -> file) with ``Access-Control-Allow-Origin: *``."""

    daemon_threads = True

    def __init__(self) -> None:
        self.routes: dict[str, Path] = {}
        super().__init__(("127.0.0.1", 0), _FileHandler)


class _FileHandler(http.server.BaseHTTPRequestHandler):
    server: _Files

    def do_GET(self) -> None:  # noqa: N802 - the http.server API
        self._send(body=True)

    def do_HEAD(self) -> None:  # noqa: N802
        self._send(body=False)

    def _send(self, body: bool) -> None:
        path = self.server.routes.get(urllib.parse.urlsplit(self.path).path)
        data = path.read_bytes() if path is not None and path.is_file() else None
        self.send_response(200 if data is not None else 404)
        self.send_header("Access-Control-Allow-Origin", "*")
        self.send_header("Content-Type", "application/octet-stream")
        self.send_header("Content-Length", str(len(data or b"")))
        self.end_headers()
        if body and data:
            self.wfile.write(data)

    def log_message(self, *args: Any) -> None:
        pass


class _Started:
    """A context manager that ``_start()``s on entry and ``close()``s on exit, and also when
    starting fails part-way (so nothing it started is left behind)."""

    def __enter__(self):
        try:
            self._start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


class ViewerServer(_Started):
    """``rerun --serve-web`` (web viewer + an idle gRPC proxy) on free ports, with a temporary
    HOME; and the file server for the recordings. A context manager."""

    def __init__(self, home: Path, timeout: float = 30.0) -> None:
        self.home, self.timeout = home, timeout
        self.proc: subprocess.Popen | None = None
        self.files: _Files | None = None
        self._serving: threading.Thread | None = None
        self.url = ""
        self.log = home / "rerun-server.log"


    def _start(self) -> None:
        env = {k: v for k, v in os.environ.items() if not k.startswith(("RERUN", "XDG_"))}
        env.update(HOME=str(self.home), XDG_CONFIG_HOME=str(self.home / ".config"),
                   XDG_DATA_HOME=str(self.home / ".local/share"),
                   XDG_CACHE_HOME=str(self.home / ".cache"), NO_COLOR="1", RUST_LOG="info")
        with open(self.log, "wb") as log:
            self.proc = subprocess.Popen(
                [str(rerun_cli()), "--serve-web", "--bind", "127.0.0.1",
                 "--web-viewer-port", "0", "--port", "0", "--server-memory-limit", "64MB"],
                stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT, env=env,
                cwd=self.home, start_new_session=True)
        end = time.monotonic() + self.timeout
        while True:
            text = re.sub(r"\x1b\[[0-9;]*m", "", self.log.read_text(errors="replace"))
            m = re.search(r"Hosting a web-viewer at http://[^\s:]+:(\d+)", text)
            if m:
                self.url = f"http://127.0.0.1:{m.group(1)}"
                break
            if self.proc.poll() is not None or time.monotonic() > end:
                raise AssertionError(f"rerun --serve-web did not start (exit "
                                     f"{self.proc.poll()}):\n{text[-2000:]}")
            time.sleep(0.1)
        self.files = _Files()
        self._serving = threading.Thread(target=self.files.serve_forever, daemon=True)
        self._serving.start()

    def serve(self, path: Path) -> str:
        """The URL of ``path`` on the file server (404 while it does not exist)."""
        assert self.files is not None
        route = f"/{uuid.uuid4().hex}/{path.name}"
        self.files.routes[route] = Path(path)
        return f"http://127.0.0.1:{self.files.server_address[1]}{route}"

    def page(self, rrd_url: str) -> str:
        query = urllib.parse.urlencode({"url": rrd_url, "renderer": "webgl", "persist": "0"})
        return f"{self.url}/?{query}"

    def close(self) -> None:
        if self.files is not None:
            if self._serving is not None:
                self.files.shutdown()  # stops serve_forever (it would wait for one forever)
                self._serving.join(timeout=10)
            self.files.server_close()
            self.files = self._serving = None
        if self.proc is not None:
            _kill_group(self.proc.pid)
            self.proc.wait(timeout=30)
            self.proc = None


# SwiftShader WebGL2 in headless Chromium; no network beyond this machine. The viewer redraws
# continuously while a recording plays, and SwiftShader draws a 1600 x 1000 frame in about a
# core-second; compositing the page in software and running the Wasm without V8's optimising
# tier (no background recompiles of the viewer's module) take about a fifth off each check's CPU
# (3 checks side by side, twice: 47-50 -> 37-45 busy core-seconds; the pictures are unchanged).
CHROMIUM_FLAGS = ["--headless=new", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                  "--disable-gpu-compositing", "--js-flags=--liftoff-only",
                  "--enable-webgl", "--ignore-gpu-blocklist", "--no-sandbox", "--no-first-run",
                  "--no-default-browser-check", "--disable-dev-shm-usage", "--hide-scrollbars",
                  "--mute-audio", "--disable-background-networking", "--disable-extensions",
                  "--disable-component-update", "--disable-sync",
                  "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1"]
WINDOW = (1600, 1000)


class Chromium(_Started):
    """Headless Chromium driven by the DevTools protocol over ``--remote-debugging-pipe``.

    Started with :func:`os.posix_spawn` in a session of its own (so that its zygote, GPU and
    renderer processes share its process group), its commands pipe on fd 3 and its replies pipe
    on fd 4. A context manager; :meth:`close` kills the group and reaps it."""

    def __init__(self, exe: str, home: Path, window: tuple[int, int] = WINDOW) -> None:
        self.exe, self.home, self.window = exe, home, window
        self.pid: int | None = None
        self._out = self._in = -1
        self._buf = b""
        self._next = 0
        self.events: list[dict] = []
        self._targets: dict[str, str] = {}
        self.log = home / "chromium.log"


    def _start(self) -> None:
        def high(fd: int) -> int:  # out of the way of fds 0-4 in the child
            new = fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, 10)
            os.close(fd)
            return new

        cmd_r, self._out = (high(fd) for fd in os.pipe())
        self._in, resp_w = (high(fd) for fd in os.pipe())
        profile = self.home / "chromium-profile"
        argv = [self.exe, *CHROMIUM_FLAGS, f"--window-size={self.window[0]},{self.window[1]}",
                f"--user-data-dir={profile}", "--remote-debugging-pipe", "about:blank"]
        env = {**os.environ, "HOME": str(self.home)}
        log = os.open(self.log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            self.pid = os.posix_spawn(self.exe, argv, env, setsid=True, file_actions=[
                (os.POSIX_SPAWN_OPEN, 0, "/dev/null", os.O_RDONLY, 0),
                (os.POSIX_SPAWN_DUP2, log, 1), (os.POSIX_SPAWN_DUP2, log, 2),
                (os.POSIX_SPAWN_DUP2, cmd_r, 3), (os.POSIX_SPAWN_DUP2, resp_w, 4)])
        finally:
            os.close(log)
            os.close(cmd_r)
            os.close(resp_w)
        self.call("Target.getTargets", timeout=60.0)  # answers once the browser is up

    def _recv(self, deadline: float) -> dict:
        while b"\0" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError("chromium: no DevTools reply in time")
            ready, _, _ = select.select([self._in], [], [], left)
            if ready:
                chunk = os.read(self._in, 1 << 20)
                if not chunk:
                    raise AssertionError(f"chromium exited; its log:\n{self._log_tail()}")
                self._buf += chunk
        message, self._buf = self._buf.split(b"\0", 1)
        return json.loads(message)

    def call(self, method: str, params: dict | None = None, session: str | None = None,
             timeout: float = 30.0) -> dict:
        """Send one command and wait for its reply (events meanwhile go to :attr:`events`)."""
        self._next += 1
        msg: dict[str, Any] = {"id": self._next, "method": method, "params": params or {}}
        if session:
            msg["sessionId"] = session
        os.write(self._out, json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while True:
            reply = self._recv(deadline)
            if reply.get("id") == self._next:
                if "error" in reply:
                    raise AssertionError(f"chromium: {method} failed: {reply['error']}")
                return reply.get("result", {})
            self.events.append(reply)
            del self.events[:-2000]  # the viewer logs a lot at debug level

    def open(self, url: str) -> str:
        """A new tab showing ``url``; returns its session id (for :meth:`evaluate`, ...)."""
        target = self.call("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = self.call("Target.attachToTarget", {"targetId": target, "flatten": True}
                            )["sessionId"]
        self._targets[session] = target
        self.call("Page.navigate", {"url": url}, session=session)
        return session

    def evaluate(self, session: str, expression: str, timeout: float = 30.0) -> Any:
        res = self.call("Runtime.evaluate", {"expression": expression, "returnByValue": True,
                                             "awaitPromise": True}, session=session,
                        timeout=timeout)
        if "exceptionDetails" in res:
            raise AssertionError(f"chromium: {expression[:60]!r} threw "
                                 f"{res['exceptionDetails'].get('text')}")
        return res.get("result", {}).get("value")

    def screenshot(self, session: str) -> bytes:
        shot = self.call("Page.captureScreenshot", {"format": "png"}, session=session,
                         timeout=60.0)
        return base64.b64decode(shot["data"])

    def close_tab(self, session: str) -> None:
        target = self._targets.pop(session, None)
        if target is not None and self.pid is not None:
            self.call("Target.closeTarget", {"targetId": target})

    def _log_tail(self) -> str:
        try:
            return self.log.read_text(errors="replace")[-2000:]
        except OSError:
            return ""

    def close(self) -> None:
        for fd in (self._out, self._in):
            if fd >= 0:
                os.close(fd)
        self._out = self._in = -1
        if self.pid is not None:
            _kill_group(self.pid)
            os.waitpid(self.pid, 0)
            self.pid = None


# ----------------------------------------------------------------------------- the check

# window._handle is the viewer's WebHandle, set once the app has started (index.html)
_STATE_JS = r"""(() => {
  const h = window._handle;
  if (!h) return null;
  if (h.has_panicked()) return {panic: String(h.panic_message())};
  const bytes = h.viewer_state();
  let s = '';
  for (let i = 0; i < bytes.length; i++) s += String.fromCharCode(bytes[i]);
  return {state: btoa(s)};
})()"""
# ViewerControlRequest { set_time_cursor (6): {timeline (2): {name (1)}, time (3): {time (1)}} },
# play (4) left out: paused
_CURSOR_JS = r"""(async () => {
  const bytes = new Uint8Array(__REQUEST__);
  await window._handle.viewer_control(bytes);
  return true;
})()"""


def _varint_bytes(value: int) -> list[int]:
    out = []
    while True:
        byte, value = value & 0x7F, value >> 7
        out.append(byte | (0x80 if value else 0))
        if not value:
            return out


def _message(number: int, payload: list[int]) -> list[int]:
    return [number << 3 | 2, *_varint_bytes(len(payload)), *payload]


def set_time_cursor_request(timeline: str, time_ns: int) -> list[int]:
    """An encoded ``ViewerControlRequest`` moving the time cursor (paused)."""
    name = list(timeline.encode())
    body = _message(2, _message(1, name)) + _message(3, [0x08, *_varint_bytes(time_ns)])
    return _message(6, body)


# ViewerControlRequest { get_viewer_logs (2): {} }
_LOGS_JS = r"""(async () => {
  const h = window._handle;
  if (!h) return null;
  const bytes = await h.viewer_control(new Uint8Array([0x12, 0x00]));
  let s = '';
  for (let i = 0; i < bytes.length; i++) s += String.fromCharCode(bytes[i]);
  return btoa(s);
})()"""


def _close(a: np.ndarray, rgb: Sequence[int], tol: int) -> np.ndarray:
    return np.all(np.abs(a[..., :3].astype(int) - np.asarray(rgb, int)) <= tol, axis=-1)


def picture_stats(png: bytes, colors: Iterable[Sequence[int]], split: float = 0.6,
                  tol: int = 12, tiles: tuple[int, int] = (4, 3)) -> dict[str, Any]:
    """What a screenshot shows: ``distinct`` colours, ``busy_tiles`` (tiles of a
    ``tiles`` grid over the views, without the top bar and the time panel, whose pixels are not
    all alike) and, per colour, the ``left`` / ``right`` pixel counts within ``tol`` of it
    (left: the first ``split`` of the width)."""
    from PIL import Image

    a = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    h, w, _ = a.shape
    views = a[int(0.04 * h):int(0.72 * h)]  # below the top bar, above the time panel
    cut = int(split * w)
    tx, ty = tiles
    vh = views.shape[0]
    busy = 0
    for i in range(ty):
        for j in range(tx):
            tile = views[i * vh // ty:(i + 1) * vh // ty, j * w // tx:(j + 1) * w // tx]
            busy += int(tile.reshape(-1, 3).std(axis=0).max() > 4.0)
    flat = a.reshape(-1, 3)
    distinct = len(np.unique(flat[:: max(1, flat.shape[0] // 200_000)], axis=0))
    counts = {tuple(int(c) for c in rgb): {"left": int(_close(views[:, :cut], rgb, tol).sum()),
                                           "right": int(_close(views[:, cut:], rgb, tol).sum())}
              for rgb in colors}
    return {"size": (w, h), "distinct": distinct, "busy_tiles": busy, "tiles": tx * ty,
            "colors": counts}


def _enough(stats: dict, min_left: int, min_right: int) -> list[str]:
    """What the picture lacks (empty when it shows the views and the lines)."""
    lacks = []
    if stats["distinct"] < 64:
        lacks.append(f"only {stats['distinct']} distinct colours")
    if stats["busy_tiles"] < stats["tiles"] - 2:
        lacks.append(f"only {stats['busy_tiles']} of {stats['tiles']} tiles are not uniform")
    for rgb, c in stats["colors"].items():
        if c["left"] < min_left or c["right"] < min_right:
            lacks.append(f"colour {rgb}: {c['left']} pixels left, {c['right']} right")
    return lacks


class RecordingBrowser(_Started):
    """The web viewer server and one headless Chromium, to check several recordings
    (:meth:`check`); a context manager that removes everything it started.
    Skips the calling test when Chromium is not installed (fails in CI:
    tests/prerequisites.py)."""

    def __init__(self) -> None:
        from prerequisites import BROWSER_HINT, require

        exe = find_chromium()
        require(exe, "chromium", BROWSER_HINT)
        self.exe = exe
        self._tmp: Path | None = None
        self.server: ViewerServer | None = None
        self.chromium: Chromium | None = None

    def _start(self) -> None:
        self._tmp = home = Path(tempfile.mkdtemp(prefix="ccmpc-rerun-browser-"))
        self.server = ViewerServer(home).__enter__()
        self.chromium = Chromium(self.exe, home).__enter__()

    def close(self) -> None:
        try:
            if self.chromium is not None:
                self.chromium.close()
        finally:
            self.chromium = None
            try:
                if self.server is not None:
                    self.server.close()
            finally:
                self.server = None
                if self._tmp is not None:
                    shutil.rmtree(self._tmp, ignore_errors=True)
                    self._tmp = None

    def check(self, rrd: str | os.PathLike, *, views: Iterable[str],
              colors: Iterable[Sequence[int]] = (), recording_id: str | None = None,
              timeout: float = 60.0, grace: float = 4.0, settle: float = 20.0,
              min_left: int = 100, min_right: int = 60,
              screenshot: str | os.PathLike | None = None) -> dict[str, Any]:
        """Open ``rrd`` in the web viewer and assert that it shows ``views`` (view names of the
        active blueprint, none reporting an error) of recording ``recording_id`` (any
        ``ccmpc`` recording when None) and, in the screenshot, each of ``colors`` (RGB) over at
        least ``min_left`` pixels in the time-series column and ``min_right`` in the plan
        column. See the module docstring; returns the timings (``load_s``, ``render_s``), the
        viewer state and the picture statistics; ``screenshot`` saves the last picture."""
        assert self.server is not None and self.chromium is not None
        rrd = Path(rrd).resolve()
        if not rrd.is_file():
            raise AssertionError(f"{rrd}: no such recording")
        expected = set(views)
        colors = [tuple(int(c) for c in rgb) for rgb in colors]
        chrome = self.chromium
        start = time.monotonic()
        session = chrome.open(self.server.page(self.server.serve(rrd)))
        try:
            state, started = self._wait_loaded(session, expected, recording_id,
                                               start + timeout, grace)
            loaded = time.monotonic()
            # a loaded file plays from its start: show its end, paused (every series and the
            # last plan), so that the picture does not depend on when it is taken
            end = next(r for r in state["recordings"]
                       if r["store_id"] == state["active_store_id"])["timelines"]["time"]
            request = json.dumps(set_time_cursor_request("time", int(end or 0)))
            chrome.evaluate(session, _CURSOR_JS.replace("__REQUEST__", request))
            shots: list[tuple[float, list[str]]] = []
            while True:
                png = chrome.screenshot(session)
                stats = picture_stats(png, colors)
                lacks = _enough(stats, min_left, min_right)
                shots.append((time.monotonic() - loaded, lacks))
                if not lacks or time.monotonic() > min(loaded + settle, start + timeout):
                    break
                time.sleep(0.5)
            if screenshot is not None:
                Path(screenshot).write_bytes(png)
            assert not lacks, (f"web viewer: the picture of {rrd.name} lacks "
                               f"{'; '.join(lacks)} ({stats})")
            return {"load_s": loaded - start, "app_s": started - start, "shots": shots,
                    "render_s": time.monotonic() - loaded, "state": state, "stats": stats}
        finally:
            with contextlib.suppress(AssertionError, TimeoutError, OSError):
                chrome.close_tab(session)  # not to hide why the check failed

    def _wait_loaded(self, session: str, expected: set[str], recording_id: str | None,
                     deadline: float, grace: float) -> tuple[dict, float]:
        """Poll the viewer's state until it shows the recording with ``expected`` views."""
        chrome = self.chromium
        assert chrome is not None
        started = idle_since = None
        state: dict[str, Any] = {}
        problem = "the viewer did not start"
        while time.monotonic() < deadline:
            time.sleep(0.5)
            got = chrome.evaluate(session, _STATE_JS,
                                  timeout=min(30.0, max(5.0, deadline - time.monotonic())))
            if not got:
                continue
            if "panic" in got:
                raise AssertionError(f"web viewer panicked: {got['panic'][:2000]}")
            started = started or time.monotonic()
            state = decode_viewer_state(base64.b64decode(got["state"]))
            active = state["active_store_id"] or ""
            rec = next((r for r in state["recordings"] if r["store_id"] == active), None)
            ours = (active == f"Recording:ccmpc:{recording_id}" if recording_id
                    else active.startswith("Recording:ccmpc:"))
            names = {v["name"] for v in state["views"]}
            errors = [(v["name"], r["summary"]) for v in state["views"] for r in v["reports"]
                      if r["severity"] == "error"]
            if state["loading"]:
                idle_since = None
                problem = f"still loading {state['loading']}"
                continue
            idle_since = idle_since or time.monotonic()
            if not ours or rec is None:
                problem = (f"the active recording is {active or 'none'!r}, not "
                           f"{'Recording:ccmpc:' + (recording_id or '*')!r}")
            elif rec["timelines"].get("time") is None:
                problem = f"the recording has no 'time' timeline ({rec['timelines']})"
            elif not expected <= names:
                problem = (f"views missing: {sorted(expected - names)}; "
                           f"the viewer shows {sorted(names)}")
            elif errors:
                problem = f"views report errors: {errors}"
            else:
                return state, started
            if time.monotonic() - idle_since > grace:
                break  # everything has arrived and it is not what is expected
        logs = ""
        try:
            raw = chrome.evaluate(session, _LOGS_JS, timeout=10.0)
            logs = "\n".join(decode_viewer_logs(base64.b64decode(raw))[-15:]) if raw else ""
        except (AssertionError, TimeoutError):
            pass
        raise AssertionError(f"web viewer: {problem}\nviewer log:\n{logs}")


def check_recording_in_browser(rrd: str | os.PathLike, **kwargs: Any) -> dict[str, Any]:
    """:meth:`RecordingBrowser.check` with a browser and a viewer server of its own."""
    with RecordingBrowser() as browser:
        return browser.check(rrd, **kwargs)
