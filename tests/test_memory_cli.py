"""``dmpkit library add|list|show|export|import`` through a parser built with add_parser."""

import argparse
import os
from pathlib import Path

import numpy as np
import pytest

import dmpkit as dk
from dmpkit.errors import InvalidInputError
from dmpkit.memory.cli import add_parser


def run(argv):
    parser = argparse.ArgumentParser(prog="dmpkit")
    add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


@pytest.fixture
def model_file(tmp_path):
    t = np.linspace(0, 1, 100)
    dk.DMP(10).fit(dk.Trajectory(t, np.c_[t, t**2])).save(tmp_path / "reach.json")
    return tmp_path / "reach.json"


def test_add_list_show_export_import(tmp_path, model_file, capsys):
    db = str(tmp_path / "lib.db")
    assert run(["library", "add", db, str(model_file), "--tags", "table", "cup"]) == 0
    assert run(["library", "add", db, str(model_file), "--name", "other", "--object", "box"]) == 0
    assert "added reach@1" in capsys.readouterr().out
    assert run(["library", "list", db, "--tag", "cup"]) == 0
    out = capsys.readouterr().out
    assert "reach@1" in out and "other" not in out
    assert run(["library", "show", db, "other"]) == 0
    out = capsys.readouterr().out
    assert "object:" in out and "box" in out and "goal:" in out
    assert run(["library", "export", db, str(tmp_path / "out")]) == 0
    assert (tmp_path / "out" / "reach@1.json").read_bytes() == model_file.read_bytes()
    db2 = str(tmp_path / "lib2.db")
    assert run(["library", "import", db2, str(tmp_path / "out")]) == 0
    assert "imported 2 entries" in capsys.readouterr().out
    assert run(["library", "show", db2, "missing"]) == 2
    assert "no entry 'missing'" in capsys.readouterr().err


def test_an_old_library_is_listed_after_migrate_and_its_backup_kept(tmp_path, capsys):
    import shutil
    from pathlib import Path

    old = Path(__file__).parent / "data" / "library_schema2.db"
    db = tmp_path / "old.db"
    shutil.copyfile(old, db)
    with pytest.raises(dk.ModelFormatError, match="dmpkit library migrate"):
        run(["library", "list", str(db)])  # read-only commands never migrate
    assert db.read_bytes() == old.read_bytes()
    assert run(["library", "migrate", str(db)]) == 0
    assert "old file is kept as" in capsys.readouterr().out
    import sqlite3

    def dump(path):  # the backup is written by VACUUM INTO: the same rows, not the same bytes
        conn = sqlite3.connect(path)
        try:
            return list(conn.iterdump())
        finally:
            conn.close()

    reference = tmp_path / "reference.db"  # never open the fixture itself
    shutil.copyfile(old, reference)
    assert dump(tmp_path / "old.db.schema2.bak") == dump(reference)
    assert run(["library", "list", str(db)]) == 0
    assert "15 entries" in capsys.readouterr().err
    assert run(["library", "migrate", str(db)]) == 0
    assert "already at the current schema" in capsys.readouterr().out
    with pytest.raises(dk.InvalidInputError, match="does not exist"):
        run(["library", "migrate", str(tmp_path / "absent.db")])


DATA = Path(__file__).parent / "data" / "models"


def test_add_stores_learning_model_files(tmp_path, capsys):
    """`library add` read model files with dmpkit.io.load, which did not know the
    dmpkit.learning kinds that the library stores, shows and exports."""
    db = str(tmp_path / "lib.db")
    for name in ("learning_gmr", "learning_stiffness", "learning_hsmm", "learning_weights"):
        assert run(["library", "add", db, str(DATA / f"{name}.json")]) == 0
        assert f"added {name}@1" in capsys.readouterr().out
        assert run(["library", "show", db, name]) == 0
    assert run(["library", "export", db, str(tmp_path / "out")]) == 0
    for name in ("learning_gmr", "learning_stiffness"):
        exported = (tmp_path / "out" / f"{name}@1.json").read_bytes()
        assert exported == (DATA / f"{name}.json").read_bytes()


def test_a_failed_import_creates_no_library_file(tmp_path):
    db = tmp_path / "new.db"
    (tmp_path / "empty").mkdir()
    with pytest.raises(InvalidInputError, match="no library.json"):
        run(["library", "import", str(db), str(tmp_path / "empty")])
    assert sorted(os.listdir(tmp_path)) == ["empty"]
    with pytest.raises(InvalidInputError, match="does not exist"):
        run(["library", "import", str(db), str(tmp_path / "missing")])
    assert sorted(os.listdir(tmp_path)) == ["empty"]


def test_export_names_the_cli_flag(tmp_path, model_file, capsys):
    db = str(tmp_path / "lib.db")
    run(["library", "add", db, str(model_file)])
    out = str(tmp_path / "out")
    assert run(["library", "export", db, out]) == 0
    with pytest.raises(InvalidInputError, match="pass --overwrite") as info:
        run(["library", "export", db, out])
    assert "overwrite=True" not in str(info.value)
    assert run(["library", "export", db, out, "--overwrite"]) == 0
