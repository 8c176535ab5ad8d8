"""The SQLite motion library: storage, queries, damage, concurrency, migration, export."""

import copy
import json
import math
import multiprocessing as mp
import os
import shutil
import sqlite3
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import dmpkit as dk
from dmpkit.errors import InvalidInputError, ModelFormatError
from dmpkit.memory import Library, SkillMemory
from dmpkit.memory import library as libmod
from dmpkit.spaces import UnitQuaternion


def reach(goal, n_basis=10, seed=0):
    t = np.linspace(0.0, 1.0, 100)
    s = 10 * t**3 - 15 * t**4 + 6 * t**5
    rng = np.random.default_rng(seed)
    y = np.outer(s, goal) + 0.02 * rng.standard_normal(len(goal)) * np.sin(np.pi * t)[:, None]
    return dk.DMP(n_basis).fit(dk.Trajectory(t, y))


@pytest.fixture(scope="module")
def models():
    t = np.linspace(0, 2.0, 400)
    rhythmic = dk.RhythmicDMP(12).fit(
        dk.Trajectory(t, np.stack([np.sin(2 * np.pi * t), np.cos(4 * np.pi * t)], 1)), period=1.0
    )
    ang = 10 * (t / 2) ** 3 - 15 * (t / 2) ** 4 + 6 * (t / 2) ** 5
    quats = np.stack([np.cos(ang / 2), np.sin(ang / 2), 0 * t, 0 * t], 1)
    quat = dk.DMP(10, space=UnitQuaternion()).fit((t, quats))
    return {"reach": reach([0.5, 0.2]), "circle": rhythmic, "turn": quat}


def skill(n=3):
    rng = np.random.default_rng(1)
    x = np.exp(-4.6 * np.linspace(0, 1, 200))
    traces = [np.outer(np.sin(3 * x), np.ones(n)) + 0.01 * rng.standard_normal((200, n))]
    return SkillMemory(n, 8).fit([x], traces)


def test_add_get_versions_and_metadata(tmp_path, models):
    lib = Library(tmp_path / "lib.db")
    e1 = lib.add("reach", models["reach"], tags=["table", "reach"], object="cup", frame="base")
    other = reach([0.1, 0.9], seed=3)
    e2 = lib.add("reach", other, source="demo.csv")
    assert (e1.version, e2.version) == (1, 2)
    assert np.array_equal(lib.get("reach").weights, other.weights)  # newest by default
    assert np.array_equal(lib.get("reach", 1).weights, models["reach"].weights)
    meta = lib.entry("reach", 1)
    assert meta.tags == ("reach", "table") and meta.object == "cup" and meta.frame == "base"
    assert lib.entry("reach").source == "demo.csv"
    assert [e.label for e in lib.list()] == ["reach@1", "reach@2"]
    assert [e.label for e in lib.list(latest=True)] == ["reach@2"]
    with pytest.raises(InvalidInputError, match="reach@1 exists"):
        lib.add("reach", other, version=1)
    with pytest.raises(KeyError):
        lib.get("nothing")


def test_every_model_kind_round_trips_as_io_writes_it(tmp_path, models):
    lib = Library(tmp_path / "lib.db")
    for name, model in models.items():
        lib.add(name, model)
        model.save(tmp_path / f"{name}.json")
        # the stored text is what dmpkit.save writes (minus the final newline)
        assert lib.model_text(name) + "\n" == (tmp_path / f"{name}.json").read_text()
        back = lib.get(name)
        assert type(back) is type(model)
        assert json.dumps(back.to_dict()) == json.dumps(model.to_dict())


def test_query_by_tag_object_and_nearest_goal(tmp_path):
    lib = Library(tmp_path / "lib.db")
    goals = [[0.1, 0.1], [0.5, 0.5], [0.9, 0.2], [0.4, 0.6]]
    with lib.transaction():
        for j, g in enumerate(goals):
            lib.add(f"m{j}", reach(g), tags=["even" if j % 2 == 0 else "odd", "all"])
    assert [e.name for e in lib.query(tag="even")] == ["m0", "m2"]
    assert [e.name for e in lib.query(tag=["all", "odd"])] == ["m1", "m3"]
    assert lib.query(tag="none") == []
    near = lib.query(goal=[0.48, 0.52], k=2)
    assert [e.name for e in near] == ["m1", "m3"]
    both = lib.query(start=[0, 0], goal=[0.85, 0.25], tag="even")
    assert [e.name for e in both] == ["m2", "m0"]
    with pytest.raises(InvalidInputError, match="goal has 3 values"):  # no model of that size
        lib.query(goal=[0.1, 0.2, 0.3])


def test_delete(tmp_path):
    lib = Library(tmp_path / "lib.db")
    lib.add("a", reach([1, 1]), tags=["x"])
    lib.add("a", reach([1, 2]))
    lib.add("b", reach([2, 1]), tags=["x"])
    assert lib.delete("a", 1) == 1
    assert [e.label for e in lib.list()] == ["a@2", "b@1"]
    assert lib.delete("a") == 1
    assert [e.name for e in lib.query(tag="x")] == ["b"]  # tags went with the row
    with pytest.raises(KeyError):
        lib.delete("a")


def test_transaction_rolls_back_on_error(tmp_path):
    lib = Library(tmp_path / "lib.db")
    with pytest.raises(RuntimeError), lib.transaction():
        lib.add("a", reach([1, 1]))
        raise RuntimeError("boom")
    assert len(lib) == 0


def _edit_body(c, old, new):
    """Replace ``old`` by ``new`` in m2's record body, the digest made to match."""
    body, blob = _row(c, "m2")
    _set(c, "m2", body.replace(old, new), blob, digest=True)


def _row(conn, name):
    return conn.execute(
        "SELECT body, arrays FROM primitives WHERE name = ? AND codec = 'record'", (name,)
    ).fetchone()


def _set(conn, name, body, arrays, *, digest=False):
    """Overwrite a stored record; with ``digest``, its SHA-256 too (a careful hand edit)."""
    sql, params = "UPDATE primitives SET body = ?, arrays = ?", [body, arrays]
    if digest:
        sql += ", sha256 = ?"
        params.append(libmod._row_digest("record", body, arrays))
    conn.execute(sql + " WHERE name = ?", [*params, name])


def _flip_float(arrays, k, delta):
    values = list(struct.unpack(f"<{len(arrays) // 8}d", arrays))
    values[k] += delta
    return struct.pack(f"<{len(values)}d", *values)


DAMAGE = {  # name -> (damage(conn), what the error says)
    # caught by the SHA-256
    "truncate_body": (lambda c: _set(c, "m2", _row(c, "m2")[0][:100], _row(c, "m2")[1]), "SHA"),
    "truncate_blob": (lambda c: _set(c, "m2", _row(c, "m2")[0], _row(c, "m2")[1][:-13]), "SHA"),
    "edit_float": (
        lambda c: _set(c, "m2", _row(c, "m2")[0], _flip_float(_row(c, "m2")[1], 7, 1.0)),
        "SHA",
    ),
    "drop_blob": (lambda c: _set(c, "m2", _row(c, "m2")[0], None), "SHA"),
    # digest updated to match: caught by the record decoder or the model loader
    "blob_cut_digest_kept_in_step": (
        lambda c: _set(c, "m2", _row(c, "m2")[0], _row(c, "m2")[1][:-8], digest=True),
        "float BLOB",
    ),
    "blob_odd_length": (
        lambda c: _set(c, "m2", _row(c, "m2")[0], _row(c, "m2")[1] + b"\x00", digest=True),
        "float BLOB",
    ),
    "blob_nan": (
        lambda c: _set(
            c, "m2", _row(c, "m2")[0], _flip_float(_row(c, "m2")[1], 20, math.nan), digest=True
        ),
        "NaN",
    ),
    "body_not_json": (
        lambda c: _set(c, "m2", _row(c, "m2")[0][:-5], _row(c, "m2")[1], digest=True),
        "damaged record body",
    ),
    "body_field_edited": (
        lambda c: _edit_body(c, '"n_dims":2', '"n_dims":"two"'),
        "n_dims",
    ),
    "body_path_edited": (
        lambda c: _edit_body(c, '[["weights"]', '[["nothing"]'),
        "damaged record body",
    ),
    "unknown_codec": (
        lambda c: c.execute("UPDATE primitives SET codec = 'zip' WHERE name = 'm2'"),
        "codec",
    ),
}


@pytest.mark.parametrize("damage", sorted(DAMAGE))
def test_damaged_row_is_named_and_the_rest_loads(tmp_path, damage):
    path = tmp_path / "lib.db"
    lib = Library(path)
    lib.add_many([(f"m{j}", reach([j, 1.0])) for j in range(4)])
    lib.close()
    conn = sqlite3.connect(path)
    edit, message = DAMAGE[damage]
    edit(conn)
    conn.execute("UPDATE primitives SET goal = '[1, oops' WHERE name = 'm2'")
    conn.commit()
    conn.close()
    lib = Library(path)
    with pytest.raises(ModelFormatError, match="m2@1") as info:
        lib.get("m2")
    assert message in str(info.value)
    with pytest.raises(ModelFormatError, match="m2@1"):
        lib.export(tmp_path / "out")
    report = lib.load_all()
    assert sorted(report.models) == [("m0", 1), ("m1", 1), ("m3", 1)]
    assert list(report.errors) == [("m2", 1)]
    assert "m2@1" in str(report.errors[("m2", 1)])
    assert np.array_equal(lib.get("m3").weights, reach([3, 1.0]).weights)
    # its goal column is damaged too ('[1, oops'), so neither can give m2's goal: listed
    # without it, and left out of the ranking, with a warning naming it (never silently)
    with pytest.warns(dk.DmpkitWarning, match="m2@1.*listed without them"):
        assert [e.label for e in lib.list()] == ["m0@1", "m1@1", "m2@1", "m3@1"]
    with pytest.warns(dk.DmpkitWarning, match="m2@1.*left out of the nearest"):
        assert [e.name for e in lib.query(goal=[2.2, 1.0], k=2)] == ["m3", "m1"]
    assert list(report.vector_errors) == [("m2", 1)]


def test_refuses_other_files_and_leaves_them_untouched(tmp_path):
    text = tmp_path / "notes.db"
    text.write_bytes(b"just some text, not a database\n" * 10)
    other = tmp_path / "other.db"
    conn = sqlite3.connect(other)
    conn.execute("CREATE TABLE t (x)")
    conn.execute("INSERT INTO t VALUES (1)")
    conn.commit()
    conn.close()
    for path in (text, other):
        before = path.read_bytes()
        with pytest.raises(ModelFormatError, match="not a dmpkit library"):
            Library(path)
        assert path.read_bytes() == before
        assert not (tmp_path / (path.name + "-wal")).exists()


def test_refuses_a_newer_schema(tmp_path):
    path = tmp_path / "lib.db"
    Library(path).close()
    conn = sqlite3.connect(path)
    conn.execute("INSERT INTO schema_version VALUES (99, 'future')")
    conn.commit()
    conn.close()
    before = path.read_bytes()
    with pytest.raises(ModelFormatError, match="schema version 99"):
        Library(path)
    assert path.read_bytes() == before


def test_migrates_a_version_1_file(tmp_path):
    """A file written with schema 1 (no digests, no skills table) opens and is migrated."""
    path = tmp_path / "old.db"
    conn = sqlite3.connect(path)
    for statement in libmod._SCHEMA_V1.split(";"):
        if statement.strip():
            conn.execute(statement)
    conn.execute("INSERT INTO dmpkit_library VALUES ('application', ?)", (libmod.APPLICATION,))
    conn.execute("INSERT INTO schema_version VALUES (1, 'then')")
    model = reach([0.3, 0.4])
    text = json.dumps(model.to_dict(), indent=1)
    conn.execute(
        "INSERT INTO primitives (name, version, kind, created, goal, model) "
        "VALUES (?, 1, 'DMP', 'then', '[0.3, 0.4]', ?)",
        ("old", text),
    )
    conn.execute("INSERT INTO tags VALUES (1, 'legacy')")
    conn.commit()
    conn.close()
    lib = Library(path)
    assert lib.schema_version == libmod.SCHEMA_VERSION == 3
    assert np.array_equal(lib.get("old").weights, model.weights)
    assert lib.model_text("old") == text
    assert [e.name for e in lib.query(tag="legacy")] == ["old"]
    assert lib.entry("old").goal == (0.3, 0.4)
    lib.add_skill("old", skill())  # the table schema 2 added
    assert lib.entry("old").skills == ("default",)


FIXTURE = Path(__file__).parent / "data" / "library_schema2.db"
MODEL_FILES = Path(__file__).parent / "data" / "models"


def _dump(path) -> list[str]:
    """Every table's definition and rows (what a reader of the file sees)."""
    conn = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        return list(conn.iterdump())
    finally:
        conn.close()


def _columns(path):
    conn = sqlite3.connect(path)
    try:
        return {
            t: [r[1:] for r in conn.execute(f"PRAGMA table_info({t})")]
            for t in ("primitives", "tags", "skills")
        }
    finally:
        conn.close()


def test_migrates_a_schema_2_file_written_by_the_old_code(tmp_path):
    """tests/data/library_schema2.db was written by the schema-2 code (make_library_v2.py)."""
    path = tmp_path / "lib.db"
    shutil.copy(FIXTURE, path)
    lib = Library(path)
    assert lib.schema_version == 3
    # a backup of the old file, readable as schema 2: the same tables and rows
    assert lib.backup_path == tmp_path / "lib.db.schema2.bak"
    assert _dump(lib.backup_path) == _dump(FIXTURE)
    files = sorted(MODEL_FILES.glob("*.json"))
    assert sorted(e.name for e in lib.list(latest=True)) == sorted(
        [f.stem for f in files] + ["hand"]
    )
    for f in files:  # every model loads equal and is its file's text, byte for byte
        assert lib.get(f.stem, 1).to_dict() == dk.load(f).to_dict()
        assert lib.model_text(f.stem, 1) + "\n" == f.read_text()
    assert lib.model_text("hand") == json.dumps(
        json.loads(MODEL_FILES.joinpath("spd.json").read_text()), indent=2
    )
    assert lib.get("hand").to_dict() == dk.load(MODEL_FILES / "spd.json").to_dict()
    assert [e.name for e in lib.query(tag="learning")] == [
        "learning_gmr",
        "learning_hsmm",
        "learning_stiffness",
        "learning_weights",
    ]
    assert lib.entry("dmp_pastor", 1).skills == ("wrench",)
    assert lib.entry("dmp_pastor", 1).tags == ("primitive", "t2")
    assert lib.entry("hand").tags == ("hand",) and lib.entry("dmp_pastor", 2).tags == ("primitive",)
    assert lib.skill("dmp_pastor", "wrench", version=1).n_executions == 1
    assert lib.entry("dmp_pastor", 2).frame == "base"
    assert lib.entry("so3").object == "cup" and lib.entry("so3").source == "so3.json"
    # stored as records now, except the hand-laid-out file (kept verbatim)
    conn = sqlite3.connect(path)
    codecs = dict(conn.execute("SELECT name || '@' || version, codec FROM primitives"))
    conn.close()
    assert codecs.pop("hand@1") == "text" and set(codecs.values()) == {"record"}
    Library(tmp_path / "fresh.db").close()
    assert _columns(path) == _columns(tmp_path / "fresh.db")  # as a new file's tables
    assert not lib.load_all().errors
    # export writes the save files; export -> import -> export is byte for byte
    lib.export(tmp_path / "out")
    for f in files:
        assert (tmp_path / "out" / f"{f.stem}@1.json").read_bytes() == f.read_bytes()
    lib2 = Library(tmp_path / "again.db")
    lib2.import_folder(tmp_path / "out")
    lib2.export(tmp_path / "out2")
    for f in (tmp_path / "out").iterdir():
        assert (tmp_path / "out2" / f.name).read_bytes() == f.read_bytes()
    lib.close()
    assert Library(path).backup_path is None  # migrated once


def test_a_damaged_schema_2_row_stays_damaged_and_named(tmp_path):
    path = tmp_path / "lib.db"
    shutil.copy(FIXTURE, path)
    conn = sqlite3.connect(path)
    conn.execute("UPDATE primitives SET model = substr(model, 1, 300) WHERE name = 'rhythmic'")
    conn.commit()
    conn.close()
    lib = Library(path)
    with pytest.raises(ModelFormatError, match="rhythmic@1.*SHA-256"):
        lib.get("rhythmic")
    report = lib.load_all()
    assert list(report.errors) == [("rhythmic", 1)] and len(report.models) == 14


class _FailAt:
    """Replaces _migrated_row: converts rows until the ``n``-th, then fails (or exits)."""

    def __init__(self, n, action):
        self.n, self.action, self.real = n, action, libmod._migrated_row

    def __call__(self, *row):
        self.n -= 1
        if self.n == 0:
            self.action()
        return self.real(*row)


def _boom():
    raise RuntimeError("disk on fire")


def test_a_migration_that_fails_leaves_the_file_as_it_was(tmp_path, monkeypatch):
    path = tmp_path / "lib.db"
    shutil.copy(FIXTURE, path)
    monkeypatch.setattr(libmod, "_migrated_row", _FailAt(5, _boom))
    with pytest.raises(ModelFormatError, match="migrating schema 2 to 3 failed.*disk on fire"):
        Library(path)
    assert _dump(path) == _dump(FIXTURE)  # still schema 2, every row as it was
    monkeypatch.undo()
    lib = Library(path)  # and it migrates when the cause is gone
    assert lib.schema_version == 3 and not lib.load_all().errors
    assert lib.backup_path == tmp_path / "lib.db.schema2.2.bak"  # the first copy is kept


def _migrate_and_die(path):
    libmod._migrated_row = _FailAt(8, lambda: os._exit(3))
    Library(path)


def test_a_process_killed_mid_migration_leaves_the_file_as_it_was(tmp_path):
    path = tmp_path / "lib.db"
    shutil.copy(FIXTURE, path)
    proc = mp.get_context("fork").Process(target=_migrate_and_die, args=(path,))
    proc.start()
    proc.join(60)
    assert proc.exitcode == 3
    assert _dump(path) == _dump(FIXTURE)
    lib = Library(path)
    assert lib.schema_version == 3 and len(lib.load_all().models) == 15


def test_adding_never_formats_the_indented_text(tmp_path, monkeypatch, models):
    """Adding stores a compact record; the save-format text is only made for export."""

    def forbidden(data):
        raise AssertionError("json.dumps(..., indent=1) on add")

    monkeypatch.setattr(libmod, "_dumps", forbidden)
    lib = Library(tmp_path / "lib.db")
    for name, model in models.items():
        lib.add(name, model)
    lib.add_many([(f"{name}2", model) for name, model in models.items()])
    for name, model in models.items():
        assert lib.get(name).to_dict() == model.to_dict()
    monkeypatch.undo()
    for name, model in models.items():
        assert lib.model_text(name) == json.dumps(model.to_dict(), indent=1)


def test_every_saved_kind_exports_its_file_byte_for_byte(tmp_path):
    files = sorted(MODEL_FILES.glob("*.json"))
    lib = Library(tmp_path / "lib.db")
    lib.add_many([(f.stem, dk.load(f)) for f in files])
    lib.export(tmp_path / "out")
    for f in files:
        assert lib.get(f.stem).to_dict() == dk.load(f).to_dict()
        assert (tmp_path / "out" / f"{f.stem}@1.json").read_bytes() == f.read_bytes()


def test_add_many_assigns_versions_like_successive_adds(tmp_path):
    lib = Library(tmp_path / "lib.db")
    m = reach([0.2, 0.3])
    lib.add("a", m)
    got = lib.add_many(
        [
            ("a", m),
            ("b", m, {"tags": ["x", "y"], "object": "cup"}),
            {"name": "a", "model": m, "version": 7, "source": "s"},
            ("a", m),
            ("b", m),
        ]
    )
    assert got == [("a", 2), ("b", 1), ("a", 7), ("a", 8), ("b", 2)]
    assert [e.label for e in lib.list()] == ["a@1", "a@2", "a@7", "a@8", "b@1", "b@2"]
    assert lib.entry("b", 1).tags == ("x", "y") and lib.entry("a", 7).source == "s"
    created = {e.created for e in lib.list() if e.label != "a@1"}
    assert len(created) == 1  # one time for the batch
    before = _dump(tmp_path / "lib.db")
    with pytest.raises(InvalidInputError, match="a@8 exists"):
        lib.add_many([("c", m), ("a", m, {"version": 8})])
    with pytest.raises(InvalidInputError, match="c@1 exists"):
        lib.add_many([("c", m), ("c", m, {"version": 1})])
    with pytest.raises(InvalidInputError, match=r"items\[1\]: tags"):
        lib.add_many([("c", m), ("c", m, {"tags": [3]})])
    with pytest.raises(InvalidInputError, match=r"items\[0\]: unknown arguments \['colour'\]"):
        lib.add_many([{"name": "c", "model": m, "colour": "red"}])
    with pytest.raises(InvalidInputError, match=r"items\[0\]: must be"):
        lib.add_many(["c"])
    assert _dump(tmp_path / "lib.db") == before  # all or nothing
    assert lib.add_many([]) == []
    with lib.transaction():  # joins an open transaction
        lib.add_many([("c", m)])
        lib.delete("a", 1)
    assert [e.label for e in lib.list()][:2] == ["a@2", "a@7"] and lib.entry("c").version == 1


@settings(max_examples=15, deadline=None)
@given(
    st.lists(st.tuples(st.integers(-3, 3), st.integers(-3, 3)), min_size=1, max_size=12),
    st.tuples(st.integers(-3, 3), st.integers(-3, 3)),
    st.integers(1, 5),
)
def test_nearest_query_ranks_like_a_brute_force_sort(tmp_path_factory, goals, target, k):
    lib = Library(tmp_path_factory.mktemp("lib") / "lib.db")
    model = reach([0.3, 0.3])
    items = []
    for j, g in enumerate(goals):
        m = copy.deepcopy(model)
        m.goal = np.array(g, dtype=float) / 4
        items.append((f"m{j:02d}", m, {"tags": ["odd" if j % 2 else "even"]}))
    lib.add_many(items)
    t = np.array(target) / 4
    dist = {f"m{j:02d}": float(np.sum((np.array(g) / 4 - t) ** 2)) for j, g in enumerate(goals)}
    expected = sorted(dist, key=lambda n: (dist[n], n))[:k]
    assert [e.name for e in lib.query(goal=t, k=k)] == expected
    odd = sorted((n for n in dist if int(n[1:]) % 2), key=lambda n: (dist[n], n))
    assert [e.name for e in lib.query(goal=t, tag="odd")] == odd
    lib.close()


def test_skill_memories_are_stored_with_the_primitive(tmp_path):
    lib = Library(tmp_path / "lib.db")
    mem = skill()
    lib.add("wipe", reach([1, 0]), skills={"force": mem})
    back = lib.skill("wipe", "force")
    x = np.linspace(0.05, 1, 7)
    assert np.array_equal(back.mean(x), mem.mean(x)) and np.array_equal(back.std(x), mem.std(x))
    with pytest.raises(KeyError):
        lib.skill("wipe", "torque")


def test_export_import_byte_for_byte(tmp_path, models):
    lib = Library(tmp_path / "a.db")
    for name, model in models.items():
        lib.add(name, model, tags=[name, "all"], object="thing", source="test")
    lib.add("reach", reach([0.2, 0.7], seed=5), skills={"force": skill()})
    files = lib.export(tmp_path / "out")
    for name, model in models.items():  # each model file is what dmpkit.save writes
        model.save(tmp_path / f"{name}.json")
        assert (tmp_path / "out" / f"{name}@1.json").read_bytes() == (
            tmp_path / f"{name}.json"
        ).read_bytes()
        assert type(dk.load(tmp_path / "out" / f"{name}@1.json")) is type(model)
    lib2 = Library(tmp_path / "b.db")
    lib2.import_folder(tmp_path / "out")
    for e in lib.list():
        assert lib2.model_text(e.name, e.version) == lib.model_text(e.name, e.version)
        assert lib2.entry(e.name, e.version) == e
    lib2.export(tmp_path / "out2")
    for f in files:
        assert (tmp_path / "out2" / f.name).read_bytes() == f.read_bytes()
    with pytest.raises(InvalidInputError, match="exists"):
        lib2.import_folder(tmp_path / "out")
    assert len(lib2) == len(lib)  # the failed import added nothing
    lib2.import_folder(tmp_path / "out", replace=True)
    assert len(lib2) == len(lib)
    assert lib2.skill("reach", "force", version=2).n_executions == 1


def test_import_names_a_damaged_file_and_imports_nothing(tmp_path):
    lib = Library(tmp_path / "a.db")
    lib.add("a", reach([1, 1]))
    lib.add("b", reach([1, 2]))
    lib.export(tmp_path / "out")
    bad = tmp_path / "out" / "b@1.json"
    bad.write_text(bad.read_text()[:100])
    lib2 = Library(tmp_path / "b.db")
    with pytest.raises(ModelFormatError, match="b@1.json"):
        lib2.import_folder(tmp_path / "out")
    assert len(lib2) == 0


def _run_processes(target, args_list):
    """Run ``target(*args)`` in one forked process per ``args``; all must exit cleanly."""
    ctx = mp.get_context("fork")
    procs = [ctx.Process(target=target, args=args) for args in args_list]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
    assert [p.exitcode for p in procs] == [0] * len(procs)


def _writer(path, worker, n):
    lib = Library(path, timeout=0.05, retries=50)  # short busy timeout: exercise the retries
    for j in range(n):
        if j % 5 == 0:
            with lib.transaction():
                lib.add("shared", reach([worker, j]), tags=[f"w{worker}"], source=f"{worker}:{j}")
                lib.add(f"own{worker}", reach([j, worker]))
        else:
            lib.add("shared", reach([worker, j]), tags=[f"w{worker}"], source=f"{worker}:{j}")
    lib.close()


def test_four_processes_writing_at_once_lose_nothing(tmp_path):
    path = tmp_path / "lib.db"
    Library(path).close()
    n = 40
    _run_processes(_writer, [(path, w, n) for w in range(4)])
    lib = Library(path)
    shared = [e for e in lib.list() if e.name == "shared"]
    assert sorted(e.version for e in shared) == list(range(1, 4 * n + 1))  # no gap, no clash
    assert sorted(e.source for e in shared) == sorted(
        f"{w}:{j}" for w in range(4) for j in range(n)
    )
    for w in range(4):
        assert len(lib.query(tag=f"w{w}")) == n
        assert [e.version for e in lib.list() if e.name == f"own{w}"] == list(range(1, n // 5 + 1))
    assert not lib.load_all().errors


def test_bad_input(tmp_path):
    lib = Library(tmp_path / "lib.db")
    with pytest.raises(InvalidInputError, match="name"):
        lib.add("", reach([1, 1]))
    with pytest.raises(InvalidInputError, match="model"):
        lib.add("x", object())
    with pytest.raises(InvalidInputError, match="tags"):
        lib.add("x", reach([1, 1]), tags=[3])
    with pytest.raises(InvalidInputError, match="tags must not contain"):
        lib.add("x", reach([1, 1]), tags=["a\x1fb"])
    with pytest.raises(InvalidInputError, match="version"):
        lib.get("x", version=0)
    with pytest.raises(InvalidInputError, match="folder"):
        Library(tmp_path)
    ro = Library(tmp_path / "lib.db", readonly=True)
    with pytest.raises(InvalidInputError, match="read-only"):
        ro.add("x", reach([1, 1]))


TAGS = ["a", "b", "c", "d"]


@settings(max_examples=15, deadline=None)
@given(
    st.lists(st.sets(st.sampled_from(TAGS)), min_size=1, max_size=8),
    st.sets(st.sampled_from(TAGS), min_size=1),
)
def test_tag_query_matches_a_brute_force_filter(tmp_path_factory, tag_sets, wanted):
    lib = Library(tmp_path_factory.mktemp("lib") / "lib.db")
    model = reach([0.3, 0.3])
    with lib.transaction():
        for j, tags in enumerate(tag_sets):
            lib.add(f"m{j}", model, tags=sorted(tags))
    expected = [f"m{j}" for j, tags in enumerate(tag_sets) if wanted <= tags]
    assert sorted(e.name for e in lib.query(tag=sorted(wanted))) == sorted(expected)
    lib.close()


JSON = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**20), 10**20)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=8),
    lambda kids: (
        st.lists(kids, max_size=5)
        | st.lists(st.floats(allow_nan=False), max_size=5)
        | st.dictionaries(st.text(max_size=5), kids, max_size=5)
    ),
    max_leaves=30,
)


@settings(max_examples=150, deadline=None)
@given(JSON)
def test_a_record_rebuilds_the_document_and_its_text_exactly(doc):
    """Any JSON document round-trips through a record (body + float64 BLOB) to the same
    save-format text: floats bit for bit (NaN, infinities, -0.0, subnormals), ints, strings."""
    codec, body, arrays = libmod._encode(doc)
    assert codec == "record"
    back = libmod._decode_record(body, arrays, "doc")
    assert json.dumps(back, indent=1) == json.dumps(doc, indent=1)
    assert libmod._encode(back) == (codec, body, arrays)
    assert libmod._decode_record(body, arrays, "doc") == back or "NaN" in json.dumps(doc)


def _floats_replaced(doc, rng):
    """The same structure with other float values."""
    if type(doc) is float:
        return float(rng.normal())
    if isinstance(doc, dict):
        return {k: _floats_replaced(v, rng) for k, v in doc.items()}
    if isinstance(doc, list):
        return [_floats_replaced(v, rng) for v in doc]
    return doc


def _bits(values):
    return struct.pack(f"<{len(values)}d", *values)


@settings(max_examples=150, deadline=None)
@given(JSON, JSON, st.integers(0, 2**32 - 1))
def test_the_compiled_matcher_agrees_with_the_structure_walk(doc, other, seed):
    """match(doc) is True exactly when the walk gives doc the matcher's structure, and then
    it collects the same floats."""
    values = []
    sig = libmod._structure(doc, values)
    match = libmod._matcher(sig)
    for candidate in (doc, _floats_replaced(doc, np.random.default_rng(seed)), other):
        got, want = [], []
        try:
            same = libmod._structure(candidate, want) == sig
        except libmod._Fallback:
            same = False
        assert match(candidate, got) == same
        if same:
            assert _bits(got) == _bits(want)


def test_documents_a_record_cannot_describe_are_stored_as_text():
    assert libmod._encode({1: [0.5]}) == ("text", '{\n "1": [\n  0.5\n ]\n}', None)
    with pytest.raises(InvalidInputError, match="not a JSON document"):
        libmod._encode({"x": object()})


@settings(max_examples=150, deadline=None)
@given(JSON)
def test_model_text_is_exactly_json_dumps_indent_1(doc):
    """The library's fast encoder writes what dmpkit.save writes, for any JSON document."""
    assert libmod._dumps(doc) == json.dumps(doc, indent=1)
    assert libmod._dumps(doc) == json.dumps(doc, indent=1)  # again, from the cached template


# -- export file names, names, versions, folders (defects of the user trial) ----------------
def _exported_files(folder):
    manifest = json.loads((folder / "library.json").read_text())
    return manifest, [e["file"] for e in manifest["entries"]] + [
        f for e in manifest["entries"] for f in e["skills"].values()
    ]


def test_export_never_writes_two_entries_to_one_file(tmp_path):
    """'..' was written as '_..@1.json', which is also the file of '_..': one model was lost
    and the import failed on its SHA-256. Percent-encoding (of '%' and '@' too, and of
    multi-byte characters byte by byte) is injective; names equal but for case get a hash."""
    names = ["..", "_..", ".a", "%2Ea", "a@1", "a%401", "\x7e", "A", "a", "é", "%C3%A9"]
    names += ["\u0123" + "4", "\u1234", "x/y", "x%2Fy", "." * 300, "." * 301]
    lib = Library(tmp_path / "lib.db")
    models = {n: reach([j, 1.0], n_basis=5 + j % 4) for j, n in enumerate(names)}
    for n, m in models.items():
        lib.add(n, m, skills={"a@1": skill(), "A@1": skill()})
    lib.export(tmp_path / "out")
    manifest, files = _exported_files(tmp_path / "out")
    assert len({f.casefold() for f in files}) == len(files) == 3 * len(names)
    assert all(len(f.encode()) < 255 and not f.startswith(".") for f in files)
    assert sorted(os.listdir(tmp_path / "out")) == sorted([*files, "library.json"])
    back = Library(tmp_path / "back.db")
    report = back.import_folder(tmp_path / "out")
    for n, m in models.items():
        assert report.models[(n, 1)].to_dict() == m.to_dict()
        assert back.skill(n, "A@1").to_dict() == skill().to_dict()


#: names of characters that the old escaping confused ('.' at the start, '_', '%', case,
#: multi-byte) or any text (control characters, refused, and lone surrogates aside)
NAMES = st.text(st.sampled_from("._%@aA2E\u1234\u0123"), min_size=1, max_size=6) | st.text(
    st.characters(blacklist_categories=("Cc", "Cs", "Zl", "Zp")), min_size=1, max_size=12
)


@settings(max_examples=25, deadline=None)
@given(st.sets(NAMES, min_size=2, max_size=6))
def test_exported_names_round_trip_whatever_they_are(tmp_path_factory, names):
    # with the variants the old escaping mapped to one file ('.x' and '_.x') or that a
    # case-insensitive file system would (swapped case)
    names = set(names) | {v for n in list(names)[:2] for v in ("." + n, "_." + n, n.swapcase())}
    root = tmp_path_factory.mktemp("names")
    lib = Library(root / "lib.db")
    lib.add_many([(n, reach([j, 0.5])) for j, n in enumerate(sorted(names))])
    lib.export(root / "out")
    _, files = _exported_files(root / "out")
    assert len({f.casefold() for f in files}) == len(names)
    report = Library(root / "back.db").import_folder(root / "out")
    assert sorted(n for n, _ in report.models) == sorted(names)


def test_export_refuses_rather_than_overwrite_on_a_clash(tmp_path, monkeypatch):
    lib = Library(tmp_path / "lib.db")
    lib.add("a", reach([1, 1]))
    lib.add("b", reach([2, 2]))
    lib.add("c", reach([3, 3]))
    monkeypatch.setattr(libmod, "_file_stem", lambda name, version: "same")
    monkeypatch.setattr(libmod, "_suffix", lambda identity: "~0")  # as if SHA-256 collided
    with pytest.raises(InvalidInputError, match="would both be written"):
        lib.export(tmp_path / "out")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "name", ["a\nb", "tab\there", "nul\x00", "cr\r", "del\x7f", "ls\u2028", "\ud800"]
)
def test_names_with_control_characters_are_refused(tmp_path, name):
    lib = Library(tmp_path / "lib.db")
    with pytest.raises(InvalidInputError, match="name must not contain control"):
        lib.add(name, reach([1, 1]))
    with pytest.raises(InvalidInputError, match="items\\[0\\]: name"):
        lib.add_many([(name, reach([1, 1]))])
    with pytest.raises(InvalidInputError, match="tags"):
        lib.add("ok", reach([1, 1]), tags=[name])
    with pytest.raises(InvalidInputError, match="object"):
        lib.add("ok", reach([1, 1]), object=name)
    assert len(lib) == 0


def test_version_must_fit_sqlite_integer(tmp_path):
    lib = Library(tmp_path / "lib.db")
    for bad in (10**30, 2**63, -1, 0, 1.0, True):
        with pytest.raises(InvalidInputError, match="version"):
            lib.add("v", reach([1, 1]), version=bad)
    assert lib.add("v", reach([1, 1]), version=2**63 - 1).version == 2**63 - 1
    with pytest.raises(InvalidInputError, match="give a version"):
        lib.add("v", reach([1, 1]))
    assert lib.add("v", reach([1, 1]), version=3).version == 3
    with pytest.raises(InvalidInputError, match="version"):
        lib.get("v", version=10**30)


def test_export_to_a_file_or_over_files_is_refused(tmp_path):
    lib = Library(tmp_path / "lib.db")
    lib.add("a", reach([1, 1]))
    (tmp_path / "file").write_text("mine")
    with pytest.raises(InvalidInputError, match="is a file"):
        lib.export(tmp_path / "file")
    assert (tmp_path / "file").read_text() == "mine"
    out = tmp_path / "out"
    out.mkdir()
    (out / "a@1.json").write_text("mine")  # a user's file where the export would write
    with pytest.raises(InvalidInputError, match="overwrite=True"):
        lib.export(out)
    assert (out / "a@1.json").read_text() == "mine" and not (out / "library.json").exists()
    (out / "library.json").write_text("{}")  # not an export: never replaced
    with pytest.raises(InvalidInputError, match="not a dmpkit library export"):
        lib.export(out, overwrite=True)
    assert (out / "library.json").read_text() == "{}"


def test_export_overwrite_removes_only_files_of_the_previous_export(tmp_path):
    lib = Library(tmp_path / "lib.db")
    lib.add("k", reach([1, 1]), skills={"s": skill()})
    lib.add("keep", reach([2, 2]))
    out = tmp_path / "out"
    lib.export(out)
    (out / "notes.json").write_text("mine")
    (out / "k@2.json").write_text("mine too")  # not listed by the previous manifest
    lib.delete("k")
    with pytest.raises(InvalidInputError, match="overwrite=True"):
        lib.export(out)
    lib.export(out, overwrite=True)
    assert sorted(os.listdir(out)) == ["k@2.json", "keep@1.json", "library.json", "notes.json"]
    assert Library(tmp_path / "back.db").import_folder(out).models.keys() == {("keep", 1)}


def test_an_export_that_fails_midway_leaves_the_folder_as_it_was(tmp_path, monkeypatch):
    lib = Library(tmp_path / "lib.db")
    lib.add("a", reach([1, 1]), skills={"s": skill()})
    lib.add("b", reach([2, 2]))
    out = tmp_path / "out"
    lib.export(out)
    (out / "library.json.tmp").write_text("a file of mine")  # the old temporary name
    before = {f: (out / f).read_bytes() for f in os.listdir(out)}
    lib.add("a", reach([3, 1]))  # the next export writes more and other files
    calls = []

    def fsync_fails_on_the_third_file(fd):
        calls.append(fd)
        if len(calls) == 3:
            raise OSError(28, "No space left on device")

    monkeypatch.setattr(libmod.os, "fsync", fsync_fails_on_the_third_file)
    with pytest.raises(OSError, match="No space left"):
        lib.export(out, overwrite=True)
    assert {f: (out / f).read_bytes() for f in os.listdir(out)} == before  # no temp left
    monkeypatch.undo()
    lib.export(out, overwrite=True)
    assert (out / "library.json.tmp").read_text() == "a file of mine"
    assert not [f for f in os.listdir(out) if f.startswith(".")]
    mode = (out / "library.json").stat().st_mode & 0o777
    assert mode == 0o666 & ~_umask()  # as an ordinary open() would create it
    back = Library(tmp_path / "back.db").import_folder(out)
    assert set(back.models) == {("a", 1), ("a", 2), ("b", 1)}


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_an_empty_file_is_not_a_library_and_is_left_untouched(tmp_path):
    path = tmp_path / "empty.db"
    path.write_bytes(b"")
    for kwargs in ({}, {"readonly": True}):
        with pytest.raises(ModelFormatError, match="empty file"):
            Library(path, **kwargs)
    assert path.read_bytes() == b"" and os.listdir(tmp_path) == ["empty.db"]
    # a new library is created complete (never seen empty by another process)
    lib = Library(tmp_path / "sub" / "new.db")
    assert lib.schema_version == libmod.SCHEMA_VERSION
    assert sorted(os.listdir(tmp_path / "sub"))[0] == "new.db"
    assert not [f for f in os.listdir(tmp_path / "sub") if f.endswith(".new")]


def test_a_goal_of_a_dimension_no_model_has_is_an_error(tmp_path):
    lib = Library(tmp_path / "lib.db")
    lib.add("a", reach([1, 1, 1]))
    lib.add("b", reach([2, 2, 2]), tags=["t"])
    with pytest.raises(InvalidInputError, match="goal has 2 values.*3 values"):
        lib.query(goal=[0.4, 0.1], k=3)
    with pytest.raises(InvalidInputError, match="start has 1 values"):
        lib.query(start=[0.4], tag="t")
    assert [e.name for e in lib.query(goal=[2, 2, 2], k=1)] == ["b"]
    assert lib.query(goal=[0.4, 0.1], tag="absent") == []  # nothing to rank: empty
    assert Library(tmp_path / "empty.db").query(goal=[0.4, 0.1]) == []


def test_importing_a_missing_or_bad_folder_says_what_is_wrong(tmp_path):
    lib = Library(tmp_path / "lib.db")
    with pytest.raises(InvalidInputError, match="does not exist"):
        lib.import_folder(tmp_path / "missing")
    (tmp_path / "file").write_text("x")
    with pytest.raises(InvalidInputError, match="is a file"):
        lib.import_folder(tmp_path / "file")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InvalidInputError, match="no library.json"):
        lib.import_folder(tmp_path / "empty")


def _create_and_add(path, worker, barrier):
    barrier.wait()  # all open the absent file at once
    lib = Library(path, timeout=0.05, retries=50)
    lib.add_many([(f"w{worker}", reach([worker, j])) for j in range(5)])
    lib.close()


def test_processes_creating_one_library_at_once_share_it(tmp_path):
    """A new library appears complete (written beside it, hard-linked into place): a process
    opening it meanwhile never meets an empty file, which is refused."""
    path = tmp_path / "new.db"
    barrier = mp.get_context("fork").Barrier(4)
    _run_processes(_create_and_add, [(path, w, barrier) for w in range(4)])
    lib = Library(path)
    assert sorted(e.label for e in lib.list()) == [
        f"w{w}@{v}" for w in range(4) for v in range(1, 6)
    ]
    assert not [f for f in os.listdir(tmp_path) if f.endswith(".new")]
