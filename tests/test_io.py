"""Atomic artifact writers: whole files or none, and nothing left behind by a killed writer."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from ccmpc import io


def _hidden(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def test_json_and_npz_round_trip_and_leave_no_temporary_file(tmp_path):
    io.write_json_atomic(tmp_path / "a.json", {"x": np.float64(1.5), "y": np.arange(3)})
    io.write_npz_atomic(tmp_path / "plan.npz", plan_x=np.ones((2, 3)))
    assert json.loads((tmp_path / "a.json").read_text()) == {"x": 1.5, "y": [0, 1, 2]}
    with np.load(tmp_path / "plan.npz", allow_pickle=False) as data:
        assert data["plan_x"].shape == (2, 3)
    assert _hidden(tmp_path) == []


def test_a_failing_writer_leaves_the_old_file_and_no_temporary_file(tmp_path):
    io.write_json_atomic(tmp_path / "a.json", {"v": 1})
    with pytest.raises(RuntimeError):
        with io.atomic_path(tmp_path / "a.json") as tmp:
            tmp.write_text("{partial")
            raise RuntimeError("killed mid-write")
    assert json.loads((tmp_path / "a.json").read_text()) == {"v": 1}
    assert _hidden(tmp_path) == []


def test_a_writer_killed_before_its_rename_is_cleaned_up_by_the_next_writer(tmp_path):
    """SIGKILL inside the block (no ``finally`` runs): the temporary file stays until the next
    write of the same artifact, which removes it; other files and other artifacts' are kept."""
    target = tmp_path / "plan.npz"
    code = textwrap.dedent(f"""
        import os, signal
        from ccmpc import io
        with io.atomic_path({str(target)!r}) as tmp:
            tmp.write_bytes(b"half an npz")
            os.kill(os.getpid(), signal.SIGKILL)
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True)
    assert proc.returncode == -signal.SIGKILL
    left = _hidden(tmp_path)
    assert len(left) == 1 and left[0].startswith(".plan.npz.part-") and left[0].endswith(".npz")
    assert not target.exists()
    # neighbours a cleanup must not touch: another artifact's temporary file, a user's dotfile
    (tmp_path / ".plan.npz.keep").write_text("user file")
    (tmp_path / ".plan.npzx.part-abcdefgh.npzx").write_text("another artifact's")
    (tmp_path / ".trajectory.parquet.part-abcdefgh.parquet").write_text("another artifact's")
    io.write_npz_atomic(target, plan_x=np.zeros(3))
    assert _hidden(tmp_path) == [".plan.npz.keep", ".plan.npzx.part-abcdefgh.npzx",
                                 ".trajectory.parquet.part-abcdefgh.parquet"]
    with np.load(target, allow_pickle=False) as data:
        assert np.array_equal(data["plan_x"], np.zeros(3))


def test_a_custom_suffix_is_cleaned_up_too(tmp_path):
    stale = tmp_path / ".run.rrd.part-zz9_ab12.rrd"
    stale.write_bytes(b"no footer")
    with io.atomic_path(tmp_path / "run.rrd", suffix=".rrd") as tmp:
        assert tmp.name.startswith(".run.rrd.part-") and tmp.suffix == ".rrd"
        tmp.write_bytes(b"whole")
    assert not stale.exists() and (tmp_path / "run.rrd").read_bytes() == b"whole"
    assert _hidden(tmp_path) == []


def test_written_files_get_the_umask_mode(tmp_path):
    umask = os.umask(0o022)
    try:
        io.write_json_atomic(tmp_path / "a.json", {})
    finally:
        os.umask(umask)
    assert (tmp_path / "a.json").stat().st_mode & 0o777 == 0o644
