"""Write a motion library file of schema 2 (the format before schema 3's compact records):

    python tests/data/make_library_v2.py tests/data/library_schema2.db

tests/data/library_schema2.db was written by this script with the library code of commit
cad1c04 (schema 2: each model stored as its ``json.dumps(..., indent=1)`` text and SHA-256);
tests/test_memory_library.py opens a copy with today's code, which migrates it, and checks that
every model loads equal and exports to the bytes of its file in tests/data/models.
"""

import json
import sqlite3
import sys
import tempfile
from pathlib import Path

import numpy as np

import dmpkit as dk
import dmpkit.learning  # noqa: F401  (registers the learning model kinds)
from dmpkit.memory import Library, SkillMemory

out = Path(sys.argv[1])
models = Path(__file__).resolve().parent / "models"
out.unlink(missing_ok=True)
lib = Library(out)
assert lib.schema_version == 2
for j, path in enumerate(sorted(models.glob("*.json"))):
    kind = "learning" if path.stem.startswith("learning") else "primitive"
    lib.add(path.stem, dk.load(path), tags=[kind, f"t{j % 3}"], object="cup", source=path.name)
lib.add("dmp_pastor", dk.load(models / "dmp_pastor.json"), tags=["primitive"], frame="base")
x = np.exp(-4.6 * np.linspace(0, 1, 50))
rng = np.random.default_rng(0)
memory = SkillMemory(2, 6).fit([x], [np.c_[np.sin(3 * x), x] + 0.01 * rng.standard_normal((50, 2))])
lib.add_skill("dmp_pastor", memory, skill="wrench", version=1)
with tempfile.TemporaryDirectory() as tmp:  # an imported file not laid out by dmpkit.save
    folder = Path(tmp)
    data = json.loads((models / "spd.json").read_text())
    (folder / "hand.json").write_text(json.dumps(data, indent=2) + "\n")
    manifest = {"format": "dmpkit.library_export", "version": 1}
    manifest["entries"] = [{"name": "hand", "version": 1, "file": "hand.json", "tags": ["hand"]}]
    (folder / "library.json").write_text(json.dumps(manifest))
    lib.import_folder(folder)
lib.close()
conn = sqlite3.connect(out)
conn.execute("PRAGMA journal_mode = DELETE")  # one file, no -wal beside it
conn.execute("VACUUM")
conn.close()
