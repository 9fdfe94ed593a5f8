"""Atomic artifact writers: whole files or none, and nothing left behind by a killed writer."""

from __future__ import annotations

import json
import logging
import os
import signal
import stat
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from ccmpc import io


def _hidden(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def _age(path, seconds):
    """Set ``path``'s modification time ``seconds`` into the past."""
    then = time.time() - seconds
    os.utime(path, (then, then))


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
    # a part younger than STALE_AGE_S may be a live writer's (another node, another container):
    # the next writer keeps it
    io.write_npz_atomic(target, plan_x=np.ones(3))
    assert _hidden(tmp_path) == left
    _age(tmp_path / left[0], io.STALE_AGE_S + 60)
    # neighbours a cleanup must not touch, even when old: another artifact's temporary file, a
    # user's dotfile
    for name in (".plan.npz.keep", ".plan.npzx.part-abcdefgh.npzx",
                 ".trajectory.parquet.part-abcdefgh.parquet"):
        (tmp_path / name).write_text("not plan.npz's")
        _age(tmp_path / name, 2 * io.STALE_AGE_S)
    io.write_npz_atomic(target, plan_x=np.zeros(3))
    assert _hidden(tmp_path) == [".plan.npz.keep", ".plan.npzx.part-abcdefgh.npzx",
                                 ".trajectory.parquet.part-abcdefgh.parquet"]
    with np.load(target, allow_pickle=False) as data:
        assert np.array_equal(data["plan_x"], np.zeros(3))


def test_a_stale_part_is_removed_by_age_only(tmp_path):
    """A part just younger than STALE_AGE_S is kept, one just older removed (custom suffix)."""
    old, young = tmp_path / ".run.rrd.part-zz9_ab12.rrd", tmp_path / ".run.rrd.part-yy8_cd34.rrd"
    for part, age in ((old, io.STALE_AGE_S + 60), (young, io.STALE_AGE_S - 60)):
        part.write_bytes(b"no footer")
        _age(part, age)
    with io.atomic_path(tmp_path / "run.rrd", suffix=".rrd") as tmp:
        assert tmp.name.startswith(".run.rrd.part-") and tmp.suffix == ".rrd"
        tmp.write_bytes(b"whole")
    assert not old.exists() and young.exists()
    assert (tmp_path / "run.rrd").read_bytes() == b"whole"
    assert _hidden(tmp_path) == [young.name]


def test_a_jobs_own_outputs_lose_every_part_at_its_start(tmp_path):
    """``remove_parts`` (each stage script's first call, under Snakemake's lock) removes the
    parts of the given outputs whatever their age and suffix; another file's part stays."""
    fresh = tmp_path / ".trajectory.rrd.part-pjlk53uo.rrd"
    other_suffix = tmp_path / ".summary.json.part-ab12cd34.tmp"
    neighbour = tmp_path / ".plan.npz.part-ef56gh78.npz"
    for part in (fresh, other_suffix, neighbour):
        part.write_bytes(b"half")
    (tmp_path / "summary.json").write_text("{}")
    io.remove_parts([tmp_path / "trajectory.rrd", str(tmp_path / "summary.json")])
    assert _hidden(tmp_path) == [neighbour.name]
    assert (tmp_path / "summary.json").read_text() == "{}"  # the artifact itself is left


# ---- mode, durability ------------------------------------------------------------------------
@pytest.mark.parametrize("umask", [0o022, 0o027, 0o002])
def test_written_files_get_the_mode_of_the_umask_read_at_import(tmp_path, umask):
    """A process started with ``umask``: ccmpc.io reads it once (UMASK) and every artifact gets
    ``0o666 & ~umask``, as ``open`` would give."""
    target = tmp_path / "a.json"
    code = textwrap.dedent(f"""
        import os
        os.umask({umask:#o})
        from ccmpc import io
        io.write_json_atomic({str(target)!r}, {{}})
        print(oct(io.UMASK))
    """)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert int(proc.stdout, 8) == umask
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask


def test_a_write_leaves_the_process_umask_alone(tmp_path, monkeypatch):
    def no_umask(_mask):
        raise AssertionError("os.umask called by a write")

    monkeypatch.setattr(os, "umask", no_umask)
    io.write_json_atomic(tmp_path / "a.json", {"v": 1})
    assert (tmp_path / "a.json").stat().st_mode & 0o777 == 0o666 & ~io.UMASK


def test_the_file_is_fsynced_before_its_rename_and_the_folder_after(tmp_path, monkeypatch):
    """``os.fsync`` counted: the temporary file while the artifact does not exist yet, then
    the folder (whose entry is the rename) once it does; a new folder's entry in its parent."""
    target = tmp_path / "new" / "a.json"
    synced = []
    real = os.fsync

    def counting(fd):
        st = os.fstat(fd)
        kind = "dir" if stat.S_ISDIR(st.st_mode) else "file"
        synced.append((kind, st.st_ino, target.exists()))
        real(fd)

    monkeypatch.setattr(os, "fsync", counting)
    io.write_json_atomic(target, {"v": 1})
    parent, folder = tmp_path.stat().st_ino, target.parent.stat().st_ino
    assert synced == [("dir", parent, False), ("file", target.stat().st_ino, False),
                      ("dir", folder, True)]


# ---- checked loaders: one line naming the file and the field ---------------------------------
def _one_line(err, *parts):
    msg = str(err.value)
    assert "\n" not in msg and all(p in msg for p in parts), msg
    return msg


@pytest.mark.parametrize("content, what", [
    (None, "file not found"),
    (b"", "not valid JSON"),
    (b'{"run_id": "main", "iae": 1.5', "not valid JSON"),   # truncated
    (b"\x89PNG\r\n\x1a\n\xff\xfe\x00garbage", "not UTF-8"),
    (b'{"run_id": "main", "iae": NaN}', "NaN is not a JSON number"),
    (b'{"run_id": "main", "iae": -Infinity}', "Infinity is not a JSON number"),
])
def test_read_json_names_the_file(tmp_path, content, what):
    path = tmp_path / "summary.json"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(io.ArtifactError) as err:
        io.read_json(path)
    _one_line(err, str(path), what)


@pytest.mark.parametrize("doc, field, what", [
    ({"status": "completed"}, "run_id", "missing"),
    ({"run_id": 3, "status": "completed"}, "run_id", "must be a string"),
    ({"run_id": "main", "status": "completed", "solve": {"mean": "fast"}}, "solve.mean",
     "must be a finite number or null"),
    ({"run_id": "main", "status": "completed", "solve": {"mean": True}}, "solve.mean",
     "must be a finite number or null"),
    ({"run_id": "main", "status": "completed", "solve": []}, "solve", "must be an object"),
    ([1, 2], "(top level)", "must be an object"),
])
def test_read_json_checks_the_fields(tmp_path, doc, field, what):
    path = tmp_path / "summary.json"
    path.write_text(json.dumps(doc))
    fields = {"run_id": str, "status": str, "solve": {"mean": (float, None)}}
    with pytest.raises(io.ArtifactError) as err:
        io.read_json(path, fields)
    assert _one_line(err, str(path)).startswith(f"{path}: {field}: {what}")


def test_read_json_accepts_what_the_writer_writes(tmp_path):
    doc = {"run_id": "main", "status": "completed", "solve": {"mean": None}, "n": 2}
    io.write_json_atomic(tmp_path / "s.json", {**doc, "x": float("nan")})
    fields = {"run_id": str, "status": str, "solve": {"mean": (float, None)}, "n": int}
    assert io.read_json(tmp_path / "s.json", fields) == {**doc, "x": None}


def _frame():
    pd = pytest.importorskip("pandas")
    return pd.DataFrame({"t": [0.0, 1.0, 2.0], "x1": [1.0, 2.0, 3.0], "status": ["a", "b", ""]})


def test_read_parquet_garbage_truncated_and_missing_columns(tmp_path):
    path = tmp_path / "trajectory.parquet"
    _frame().to_parquet(path, index=False)
    assert list(io.read_parquet(path, ["t", "x1"]).columns) == ["t", "x1", "status"]
    whole = path.read_bytes()
    with pytest.raises(io.ArtifactError) as err:
        io.read_parquet(path, ["t", "x2", "u"])
    assert _one_line(err, str(path)) == f"{path}: column x2: missing (and 1 more)"
    for bad in (whole[: len(whole) // 2], bytes(range(256)) * 4, b""):
        path.write_bytes(bad)
        with pytest.raises(io.ArtifactError) as err:
            io.read_parquet(path)
        _one_line(err, str(path), "not a readable Parquet file")


def _table(tmp_path):
    df = _frame()
    path = tmp_path / "sweep.csv"
    df.to_csv(path, index=False)
    meta = {"rows": len(df), "columns": {c: "" for c in df.columns}}
    (tmp_path / "sweep.meta.json").write_text(json.dumps(meta))
    return path, meta


def test_read_csv_checks_its_sidecar(tmp_path):
    path, meta = _table(tmp_path)
    df, got = io.read_csv(path, ["t"], keep_default_na=True)
    assert len(df) == 3 and got == meta
    text = path.read_text()
    lines = text.splitlines(keepends=True)
    cases = [
        (text[:-4], "truncated (the last line has no newline)"),          # cut in its last line
        ("".join(lines[:-1]), "rows: 2 in the file, 3 in its sidecar"),   # a whole line lost
        (text.replace("x1", "x9", 1), "column x1: missing (its sidecar sweep.meta.json"),
        (text.replace("x1,", "x1,x1b,", 1), "column x1b: not in its sidecar"),
        ("t,status,x1\n" + "".join(lines[1:]), "column status: out of the order"),
        ('"t,x1\n', "not a readable CSV file"),
    ]
    for content, what in cases:
        path.write_text(content)
        with pytest.raises(io.ArtifactError) as err:
            io.read_csv(path)
        _one_line(err, str(path), what)
    path.write_text(text)
    with pytest.raises(io.ArtifactError) as err:
        io.read_csv(path, ["u"])
    _one_line(err, f"{path}: column u: missing")
    (tmp_path / "sweep.meta.json").write_text(json.dumps({"columns": meta["columns"]}))
    with pytest.raises(io.ArtifactError) as err:
        io.read_csv(path)
    _one_line(err, f"{tmp_path / 'sweep.meta.json'}: rows: missing")


def test_read_npz_without_pickle(tmp_path):
    path = tmp_path / "plan.npz"
    io.write_npz_atomic(path, plan_x=np.ones((2, 3)), plan_t=np.arange(2.0))
    got = io.read_npz(path, ["plan_x"])
    assert sorted(got) == ["plan_t", "plan_x"] and np.array_equal(got["plan_x"], np.ones((2, 3)))
    with pytest.raises(io.ArtifactError) as err:
        io.read_npz(path, ["plan_u"])
    _one_line(err, f"{path}: array plan_u: missing")
    np.savez(path, objects=np.array([{"a": 1}], dtype=object))  # needs pickle to load
    with pytest.raises(io.ArtifactError) as err:
        io.read_npz(path)
    _one_line(err, f"{path}: array objects:")
    np.save(tmp_path / "one.npy", np.zeros(2))
    with pytest.raises(io.ArtifactError) as err:
        io.read_npz(tmp_path / "one.npy")
    _one_line(err, "not an NPZ archive")
    whole = (tmp_path / "one.npy").read_bytes()
    for bad in (b"PK\x03\x04" + bytes(60), bytes(range(200)), whole[:20]):
        path.write_bytes(bad)
        with pytest.raises(io.ArtifactError) as err:
            io.read_npz(path)
        _one_line(err, str(path), "not a readable NPZ file")


def test_one_line_errors_exits_with_one_line_and_lets_bugs_through(caplog):
    log = logging.getLogger("stage")
    with pytest.raises(SystemExit) as err:
        with io.one_line_errors("tabulate", log):
            raise io.ArtifactError("results/sims/main/summary.json", "iae", "must be\na number")
    assert err.value.code == "tabulate: results/sims/main/summary.json: iae: must be a number"
    assert caplog.records[-1].getMessage() == err.value.code.removeprefix("tabulate: ")
    with pytest.raises(KeyError):
        with io.one_line_errors("tabulate", log):
            raise KeyError("a bug keeps its traceback")
