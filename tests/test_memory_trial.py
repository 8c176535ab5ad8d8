"""Defects found by a new user's trial of the motion library, each tested at its cause.

1. a writer locked out by another process's transaction got SQLite's raw OperationalError;
2. refusing a malformed file left the ``-wal`` / ``-shm`` its read-only check created;
3. a blank name (``--name ""``, ``"   "``) was stored;
4. ``load_all`` did not check the skill memories;
5. a damaged start/goal column silently dropped the entry from the nearest-goal query.
"""

import copy
import json
import os
import re
import sqlite3
import struct
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import dmpkit as dk
from dmpkit.errors import DmpkitError, InvalidInputError, ModelFormatError
from dmpkit.memory import Library, LibraryBusyError, SkillMemory
from dmpkit.memory.cli import add_parser

SRC = str(Path(dk.__file__).resolve().parents[1])


def reach(goal, seed=0):
    t = np.linspace(0.0, 1.0, 60)
    s = 10 * t**3 - 15 * t**4 + 6 * t**5
    rng = np.random.default_rng(seed)
    y = np.outer(s, goal) + 0.02 * rng.standard_normal(len(goal)) * np.sin(np.pi * t)[:, None]
    return dk.DMP(8).fit(dk.Trajectory(t, y))


def memory():
    rng = np.random.default_rng(1)
    x = np.exp(-4.6 * np.linspace(0, 1, 100))
    return SkillMemory(2, 6).fit(
        [x], [np.outer(np.sin(3 * x), [1, 1]) + 0.01 * rng.random((100, 2))]
    )


def run(argv):
    import argparse

    parser = argparse.ArgumentParser(prog="dmpkit")
    add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


@pytest.fixture
def four(tmp_path):
    """A library of m0..m3 with goals (j, 1) (m2 nearest to (2.1, 1)); closed."""
    path = tmp_path / "lib.db"
    with Library(path) as lib:
        lib.add_many([(f"m{j}", reach([j, 1.0])) for j in range(4)])
    return path


def _sql(path, statement, params=()):
    conn = sqlite3.connect(path)
    conn.execute(statement, params)
    conn.commit()
    conn.close()


# -- 1. a writer kept out by another process's lock ----------------------------------------
def test_a_locked_library_raises_a_dmpkit_error_naming_file_wait_and_remedy(four):
    lib = Library(four, timeout=0.2, retries=2)
    other = sqlite3.connect(four, isolation_level=None)
    other.execute("BEGIN IMMEDIATE")  # another writer's open transaction
    try:
        for write in (
            lambda: lib.add("new", reach([5.0, 1.0])),
            lambda: lib.add_many([("a", reach([1.0, 1.0]))]),
            lambda: lib.delete("m0"),
            lambda: lib.transaction().__enter__(),
        ):
            with pytest.raises(LibraryBusyError) as info:
                write()
            exc = info.value
            assert isinstance(exc, DmpkitError) and isinstance(exc, TimeoutError)
            assert isinstance(exc.__cause__, sqlite3.OperationalError)  # SQLite's, kept
            msg = str(exc)
            assert str(four) in msg and "\n" not in msg
            assert "timeout=" in msg and "retries=" in msg and "3 attempts" in msg
            waited = float(re.search(r"waiting ([0-9.e+-]+) s", msg).group(1))
            # 3 attempts of a 0.2 s busy timeout each: at least 0.6 s (0.65-0.75 s seen);
            # 0.3 leaves room for a busy handler that gives up a little early
            assert waited >= 0.3
    finally:
        other.execute("ROLLBACK")
        other.close()
    assert lib._depth == 0  # the refused transaction() left no half-open state
    # nothing was written, nothing lost; the library works once the lock is gone
    assert [e.label for e in lib.list()] == ["m0@1", "m1@1", "m2@1", "m3@1"]
    assert lib.add("new", reach([5.0, 1.0])).label == "new@1"


def _hold_lock(path, ready, done):
    conn = sqlite3.connect(path, isolation_level=None)
    conn.execute("BEGIN IMMEDIATE")
    ready.set()
    done.wait(30)
    conn.execute("ROLLBACK")
    conn.close()


def test_the_command_line_prints_one_line_and_fails_while_another_process_writes(four, tmp_path):
    import multiprocessing as mp

    model = tmp_path / "m.json"
    reach([0.3, 0.4]).save(model)
    ctx = mp.get_context("fork")
    ready, done = ctx.Event(), ctx.Event()
    holder = ctx.Process(target=_hold_lock, args=(four, ready, done))
    holder.start()
    try:
        assert ready.wait(30)
        env = {**os.environ, "PYTHONPATH": SRC}
        cmd = [sys.executable, "-c", "import sys, dmpkit.cli as c; sys.exit(c.main())"]
        out = subprocess.run(
            [*cmd, "library", "add", str(four), str(model), "--timeout", "0.1", "--retries", "1"],
            capture_output=True,
            text=True,
            env=env,
            timeout=120,
        )
    finally:
        done.set()
        holder.join(30)
    assert out.returncode != 0
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), out.stderr
    assert str(four) in lines[0] and "--timeout" in lines[0] and "Traceback" not in out.stderr
    with Library(four) as lib:
        assert "m" not in lib.names() and len(lib) == 4


# -- 2. refusing a file leaves no side files ----------------------------------------------
def _half(four, tmp_path):
    data = four.read_bytes()
    half = tmp_path / "half.db"
    half.write_bytes(data[: len(data) // 2])
    return half


@pytest.mark.parametrize("readonly", [False, True])
def test_a_truncated_library_is_refused_and_leaves_no_wal_or_shm(four, tmp_path, readonly):
    half = _half(four, tmp_path)
    before, content = sorted(os.listdir(tmp_path)), half.read_bytes()
    with pytest.raises(ModelFormatError, match="half.db"):
        Library(half, readonly=readonly)
    assert sorted(os.listdir(tmp_path)) == before  # no half.db-wal, half.db-shm
    assert half.read_bytes() == content


def test_another_wal_mode_database_is_refused_and_leaves_no_side_files(tmp_path):
    other = tmp_path / "app.db"
    conn = sqlite3.connect(other)
    conn.execute("PRAGMA journal_mode = WAL")
    conn.execute("CREATE TABLE t (x)")
    conn.commit()
    conn.close()
    before = sorted(os.listdir(tmp_path))
    with pytest.raises(ModelFormatError, match="not a dmpkit library"):
        Library(other)
    assert sorted(os.listdir(tmp_path)) == before == ["app.db"]


def test_side_files_that_existed_before_are_never_touched(four, tmp_path):
    half = _half(four, tmp_path)
    wal, shm = Path(f"{half}-wal"), Path(f"{half}-shm")
    wal.write_bytes(b"")  # another process's (empty) WAL: not this check's to remove
    with pytest.raises(ModelFormatError):
        Library(half)
    assert wal.exists() and wal.read_bytes() == b""
    assert shm.exists()  # indexes that WAL: kept with it
    wal.unlink()
    shm.write_bytes(b"\x01" * 100)
    with pytest.raises(ModelFormatError):
        Library(half)
    # kept (SQLite rewrites the index of any -shm it is first to open: its contents are
    # SQLite's, not data); the empty -wal this check created is removed
    assert shm.exists() and not wal.exists()


# -- 3. blank names ---------------------------------------------------------------------
@pytest.mark.parametrize("name", ["", " ", "   ", "\u3000", " \u00a0 "])
def test_a_blank_name_is_refused(tmp_path, name):
    lib = Library(tmp_path / "lib.db")
    with pytest.raises(InvalidInputError, match="name"):
        lib.add(name, reach([1.0, 1.0]))
    with pytest.raises(InvalidInputError, match=r"items\[1\].*name"):
        lib.add_many([("ok", reach([1.0, 1.0])), (name, reach([1.0, 1.0]))])
    if name:
        for kwargs in ({"tags": ["a", name]}, {"object": name}, {"frame": name}):
            with pytest.raises(InvalidInputError, match="blank"):
                lib.add("ok", reach([1.0, 1.0]), **kwargs)
        with pytest.raises(InvalidInputError, match="skill name.*blank"):
            lib.add("ok", reach([1.0, 1.0]), skills={name: memory()})
    assert len(lib) == 0


@pytest.mark.parametrize("name", ["", "  "])
def test_the_command_line_refuses_a_blank_name_before_creating_the_library(tmp_path, name, capsys):
    from dmpkit.cli import main

    model = tmp_path / "m2.json"
    reach([1.0, 1.0]).save(model)
    db = tmp_path / "lib.db"
    with pytest.raises(InvalidInputError, match="--name"):
        run(["library", "add", str(db), str(model), "--name", name])
    assert main(["library", "add", str(db), str(model), "--name", name]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --name must") and err.count("\n") == 1
    assert not db.exists()  # nothing stored as m2@1, no file made
    assert run(["library", "add", str(db), str(model)]) == 0  # the stem, without --name
    assert [e.label for e in Library(db).list()] == ["m2@1"]


def test_an_export_holding_a_blank_name_still_imports(four, tmp_path):
    """A blank name an older dmpkit stored is kept, not refused, when its export is imported
    (and can still be looked up): nothing a user saved is lost."""
    with Library(four) as lib:
        lib.export(tmp_path / "out")
    manifest = tmp_path / "out" / "library.json"
    data = json.loads(manifest.read_text())
    data["entries"][0]["name"] = "  "
    data["entries"][0]["tags"] = [" "]
    manifest.write_text(json.dumps(data))
    lib = Library(tmp_path / "new.db")
    lib.import_folder(tmp_path / "out")
    assert "  " in lib.names() and lib.get("  ").n_dims == 2
    assert [e.name for e in lib.query(tag=" ")] == ["  "]


# -- 4. damaged skill memories --------------------------------------------------------------
SKILL_DAMAGE = {
    # edited text: caught by the digest
    "edited": lambda c: c.execute("UPDATE skills SET memory = replace(memory, '6', '7')"),
    # edited with the digest updated to match: caught by the JSON parser / the loader
    "not_json_digest_kept": lambda c: _skill_set(c, lambda t: t[:-3]),
    "field_digest_kept": lambda c: _skill_set(
        c, lambda t: t.replace('"n_basis": 6', '"n_basis": "six"')
    ),
}


def _skill_set(conn, edit):
    import hashlib

    (text,) = conn.execute("SELECT memory FROM skills").fetchone()
    text = edit(text)
    conn.execute(
        "UPDATE skills SET memory = ?, sha256 = ?",
        (text, hashlib.sha256(text.encode()).hexdigest()),
    )


@pytest.mark.parametrize("damage", sorted(SKILL_DAMAGE))
def test_load_all_and_check_report_a_damaged_skill_memory(tmp_path, damage, capsys):
    path = tmp_path / "lib.db"
    with Library(path) as lib:
        lib.add("wipe", reach([1.0, 0.0]), skills={"force": memory()})
        lib.add("push", reach([0.0, 1.0]), skills={"force": memory()})
        report = lib.load_all()
        assert report.ok and list(report.skills) == [("push", 1, "force"), ("wipe", 1, "force")]
    assert run(["library", "check", str(path)]) == 0
    capsys.readouterr()
    conn = sqlite3.connect(path)
    conn.execute(
        "DELETE FROM skills WHERE primitive = (SELECT id FROM primitives WHERE name = 'push')"
    )
    SKILL_DAMAGE[damage](conn)
    conn.execute("INSERT INTO skills SELECT 2, name, ?, ? FROM skills", ("{}", ""))  # a 2nd, broken
    conn.commit()
    conn.close()
    lib = Library(path, readonly=True)
    with pytest.raises(ModelFormatError, match="skill memory 'force' of library entry wipe@1"):
        lib.skill("wipe", "force")
    report = lib.load_all()
    assert report.errors == {} and sorted(report.models) == [("push", 1), ("wipe", 1)]
    assert sorted(report.skill_errors) == [("push", 1, "force"), ("wipe", 1, "force")]
    assert "wipe@1" in str(report.skill_errors[("wipe", 1, "force")])
    assert not report.ok and report.skills == {}
    with pytest.raises(ModelFormatError, match="skill memory 'force'"):
        lib.export(tmp_path / "out")  # never writes a skill file import would refuse
    assert not (tmp_path / "out").exists()
    assert run(["library", "check", str(path)]) == 1
    out = capsys.readouterr()
    lines = out.out.strip().splitlines()
    assert len(lines) == 2 and all(line.startswith("damaged skill memory: ") for line in lines)
    assert "wipe@1" in out.out and "push@1" in out.out
    assert "2 damaged skill memories" in out.err


# -- 5. damaged start/goal columns ----------------------------------------------------------
NAN = struct.pack("<2d", float("nan"), 1.0)
GOAL_DAMAGE = {  # SQL that damages m2's stored goal (or start)
    "goal_truncated": "UPDATE primitives SET goal = substr(goal, 1, 12) WHERE name = 'm2'",
    "goal_one_float": "UPDATE primitives SET goal = substr(goal, 1, 8) WHERE name = 'm2'",
    "goal_null": "UPDATE primitives SET goal = NULL WHERE name = 'm2'",
    "goal_text": "UPDATE primitives SET goal = '[2, 1]' WHERE name = 'm2'",
    "goal_nan": "UPDATE primitives SET goal = ? WHERE name = 'm2'",
    "start_and_goal_nan": "UPDATE primitives SET goal = ?, start = ? WHERE name = 'm2'",
    "start_truncated": "UPDATE primitives SET start = substr(start, 1, 5) WHERE name = 'm2'",
}


@pytest.mark.parametrize("damage", sorted(GOAL_DAMAGE))
def test_a_damaged_start_or_goal_is_recovered_from_the_model(four, damage):
    sql = GOAL_DAMAGE[damage]
    _sql(four, sql, (NAN,) * sql.count("?"))
    lib = Library(four)
    want = lib.get("m2")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # recovered: nothing to warn about
        nearest = lib.query(goal=[2.1, 1.0], k=3)
        assert [e.name for e in nearest] == ["m2", "m3", "m1"]  # m2 is nearest: not left out
        assert nearest[0].goal == tuple(want.goal) and nearest[0].start == tuple(want.start)
        assert lib.query(start=list(want.start), goal=[2.1, 1.0], k=1)[0].name == "m2"
        listed = {e.name: e for e in lib.list()}
        assert listed["m2"].goal == tuple(want.goal) and listed["m2"].start == tuple(want.start)
        assert lib.entry("m2").goal == tuple(want.goal)
    report = lib.load_all()
    assert report.errors == {} and list(report.vector_errors) == [("m2", 1)]
    assert "reads take them from its model" in str(report.vector_errors[("m2", 1)])
    assert run(["library", "check", str(four)]) == 1


def test_start_and_goal_both_nulled_are_reported_by_load_all(four):
    """Both columns NULL read like a model without start and goal (a GMR): reads cannot tell,
    but load_all compares them with the model and names the entry."""
    _sql(four, "UPDATE primitives SET goal = NULL, start = NULL WHERE name = 'm2'")
    lib = Library(four)
    report = lib.load_all()
    assert list(report.vector_errors) == [("m2", 1)]
    assert "queries rank by these stored values" in str(report.vector_errors[("m2", 1)])


def test_sound_libraries_report_nothing(tmp_path):
    lib = Library(tmp_path / "lib.db")
    t = np.linspace(0, 2.0, 200)
    circle = dk.RhythmicDMP(8).fit(
        dk.Trajectory(t, np.stack([np.sin(2 * np.pi * t), np.cos(2 * np.pi * t)], 1)), period=1.0
    )
    lib.add("circle", circle)  # no start/goal: both columns NULL
    lib.add("reach", reach([1.0, 2.0]), skills={"f": memory()})
    report = lib.load_all()
    assert report.ok and len(report.models) == 2 and list(report.skills) == [("reach", 1, "f")]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert [e.name for e in lib.query(goal=[1.0, 2.0])] == ["reach"]


COLUMN_DAMAGE = [  # (column, SQL expression of its new value)
    ("goal", "substr(goal, 1, 12)"),
    ("goal", "substr(goal, 1, 8)"),
    ("goal", "NULL"),
    ("goal", "'[0, 0]'"),
    ("goal", "x'000000000000f87f000000000000f03f'"),  # (NaN, 1.0)
    ("start", "substr(start, 1, 5)"),
    ("start", "x'000000000000f07f0000000000000000'"),  # (inf, 0.0)
]


@settings(max_examples=15, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.integers(-3, 3),
            st.integers(-3, 3),
            st.none() | st.integers(0, len(COLUMN_DAMAGE) - 1),
        ),
        min_size=1,
        max_size=10,
    ),
    st.tuples(st.integers(-3, 3), st.integers(-3, 3)),
    st.integers(1, 4),
)
def test_the_nearest_query_with_damaged_columns_ranks_like_a_brute_force_sort(
    tmp_path_factory, entries, target, k
):
    """Whatever columns are damaged, the ranking is the one of the models' own goals."""
    path = tmp_path_factory.mktemp("lib") / "lib.db"
    model = reach([0.3, 0.3])
    items = []
    for j, (x, y, _) in enumerate(entries):
        m = copy.deepcopy(model)
        m.goal = np.array([x, y], dtype=float) / 4
        items.append((f"m{j:02d}", m))
    with Library(path) as lib:
        lib.add_many(items)
    for j, (_, _, damage) in enumerate(entries):
        if damage is not None:
            column, value = COLUMN_DAMAGE[damage]
            _sql(path, f"UPDATE primitives SET {column} = {value} WHERE name = 'm{j:02d}'")
    t = np.array(target) / 4
    dist = {
        f"m{j:02d}": float(np.sum((np.array([x, y]) / 4 - t) ** 2))
        for j, (x, y, _) in enumerate(entries)
    }
    expected = sorted(dist, key=lambda n: (dist[n], n))[:k]
    with Library(path, readonly=True) as lib, warnings.catch_warnings():
        warnings.simplefilter("error")
        assert [e.name for e in lib.query(goal=t, k=k)] == expected
        assert [e.goal for e in lib.list()] == [tuple(np.array([x, y]) / 4) for x, y, _ in entries]
        damaged = {(f"m{j:02d}", 1) for j, (_, _, d) in enumerate(entries) if d is not None}
        assert set(lib.load_all().vector_errors) == damaged
