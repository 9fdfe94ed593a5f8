"""A recording of the quadtank's shape (4 levels, 2 pumps) in the Rerun web viewer that ships
with rerun-sdk, in headless Chromium (SwiftShader WebGL2); see ``tests/rerun_browser.py`` for
how the check works. The recordings are written here, from synthetic data, by
:func:`ccmpc.report.recording.write_recording`; no study needs to have run.

Skips when Chromium is missing (`sudo make browser` gets it); with ``CI=true`` that is a failure.
"""

import os
import time

import numpy as np
import pytest
import rerun as rr
from rerun_browser import (
    RecordingBrowser,
    blueprint_layout,
    quadtank_run,
    series_colors,
)

from ccmpc.report import recording as record

pytestmark = pytest.mark.browser

SERIES = [f"states/x{i}" for i in range(1, 5)] + ["input/u1", "input/u2"]


@pytest.fixture(scope="module")
def browser():
    with RecordingBrowser() as b:
        yield b


@pytest.fixture(scope="module")
def quadtank(tmp_path_factory):
    """The recording, its run id, the names of its blueprint's views and its lines' colours."""
    traj, plans, meta = quadtank_run()
    path = tmp_path_factory.mktemp("rrd") / "trajectory.rrd"
    record.write_recording(path, traj, plans, meta)
    names = sorted(v["name"] for v in blueprint_layout(path)["views"].values())
    return path, meta["run_id"], names, series_colors(path, SERIES)


def test_quadtank_recording_in_the_web_viewer(browser, quadtank, tmp_path):
    path, run_id, names, colors = quadtank
    # what the blueprint holds: one view per level and per pump, and their plans
    for i in range(1, 5):
        assert any(n.startswith(f"Level of tank {i} ") and f" h{i} vs" in n for n in names)
        assert f"Plan: h{i} (time ahead [s], cm)" in names
    for j in (1, 2):
        assert f"Voltage of pump {j} v{j} [V]" in names
        assert f"Plan: v{j} (time ahead [s], V)" in names
    assert len(set(colors.values())) == 6
    start = time.monotonic()
    out = browser.check(path, views=names, colors=colors.values(), recording_id=run_id,
                        screenshot=tmp_path / "viewer.png")
    # the viewer shows exactly the blueprint's views (none of its own making), without errors
    shown = sorted(v["name"] for v in out["state"]["views"])
    assert shown == names
    assert out["state"]["viewer_version"] == rr.__version__
    assert (tmp_path / "viewer.png").stat().st_size > 10_000
    print(f"web viewer: app started {out['app_s']:.1f} s, recording loaded {out['load_s']:.1f} s,"
          f" drawn {out['render_s']:.1f} s after ({len(out['shots'])} screenshot(s)); check "
          f"{time.monotonic() - start:.1f} s; picture {out['stats']}")


def test_check_fails_without_the_blueprint(browser, quadtank, tmp_path, monkeypatch):
    """The same data without the stored blueprint: the viewer lays out views of its own, and
    the check names the missing ones."""
    _, run_id, names, _ = quadtank
    traj, plans, meta = quadtank_run()
    monkeypatch.setattr(rr.RecordingStream, "send_blueprint", lambda *a, **k: None)
    path = tmp_path / "no_blueprint.rrd"
    record.write_recording(path, traj, plans, meta)
    with pytest.raises(AssertionError, match=r"views missing: .*Level of tank 1"):
        browser.check(path, views=names, recording_id=run_id)


def test_check_fails_on_an_empty_recording(browser, quadtank, tmp_path):
    """A run with no steps: the recording has its blueprint and config but no time line."""
    _, run_id, names, colors = quadtank
    traj, _, meta = quadtank_run()
    path = tmp_path / "empty.rrd"
    record.write_recording(path, traj.iloc[:0], {}, meta)
    with pytest.raises(AssertionError, match="no 'time' timeline"):
        browser.check(path, views=names, colors=colors.values(), recording_id=run_id)


def test_check_fails_when_the_lines_are_not_drawn(browser, quadtank, tmp_path):
    """Every view of the recording's own blueprint is there, but the levels and voltages are
    NaN (only the distance is logged): the picture lacks their colours."""
    _, run_id, _, colors = quadtank
    traj, _, meta = quadtank_run()
    cols = [c for c in traj.columns if c[:1] in ("x", "u") or c.startswith("ref_")]
    traj[cols] = np.nan
    path = tmp_path / "blank.rrd"
    record.write_recording(path, traj, {}, meta)
    own = [v["name"] for v in blueprint_layout(path)["views"].values()]
    with pytest.raises(AssertionError, match=r"picture of blank.rrd lacks colour"):
        browser.check(path, views=own, colors=colors.values(), recording_id=run_id,
                      settle=3.0)


def _alive(groups: set[int]) -> list[int]:
    """Processes (not zombies) whose process group is one of ``groups``."""
    pids = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if fields[0] != "Z" and int(fields[2]) in groups:
            pids.append(int(entry))
    return pids


def test_check_fails_on_a_corrupt_or_missing_file_and_cleans_up(quadtank, tmp_path):
    """A file that is no recording: the viewer loads nothing (its log says why); a missing file
    fails before the browser. The server, Chromium and its children are gone afterwards and
    so is the temporary directory."""
    _, _, names, _ = quadtank
    bad = tmp_path / "corrupt.rrd"
    bad.write_bytes(b"not a recording " * 64)
    with pytest.raises(AssertionError) as err, RecordingBrowser() as b:
        groups = {b.chromium.pid, b.server.proc.pid}
        home = b.server.home
        assert len(_alive(groups)) >= 3  # the server, the browser and its helpers
        with pytest.raises(AssertionError, match="no such recording"):
            b.check(tmp_path / "missing.rrd", views=names)
        b.check(bad, views=names)
    assert "the active recording is 'none'" in str(err.value)
    assert "Not an RRD file" in str(err.value)  # from the viewer's own log
    assert _alive(groups) == []
    assert not home.exists()
