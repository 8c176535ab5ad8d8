"""``dmpkit studio --library FILE``: save into and open from the motion library."""

import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("httpx")
from fastapi.testclient import TestClient  # noqa: E402
from test_studio_api import mouse_samples  # noqa: E402

from dmpkit import RhythmicDMP  # noqa: E402
from dmpkit.errors import DmpkitError  # noqa: E402
from dmpkit.memory import Library  # noqa: E402
from dmpkit.studio import app as studio  # noqa: E402
from dmpkit.trajectory import Trajectory  # noqa: E402


@pytest.fixture
def setup(tmp_path):
    folder, db = tmp_path / "models", tmp_path / "lib" / "motions.db"
    client = TestClient(studio.create_app(folder, library=db))
    t, y = mouse_samples()
    model = client.post("/api/fit", json={"t": t, "y": y, "n_basis": 30}).json()["model"]
    return client, folder, db, model


def test_save_list_open_through_the_library(setup):
    client, folder, db, model = setup
    assert client.get("/api/config").json() == {"library": True}
    r = client.post(
        "/api/library/save", json={"name": "reach", "tags": "table, cup", "model": model}
    )
    assert r.status_code == 200, r.text
    assert r.json()["name"] == "reach" and r.json()["version"] == 1
    assert sorted(r.json()["tags"]) == ["cup", "table"]
    moved = dict(model, weights=(np.array(model["weights"]) * 0.5).tolist())
    r = client.post("/api/library/save", json={"name": "reach", "tags": ["table"], "model": moved})
    assert r.json()["version"] == 2  # a new version, the first is kept
    client.post("/api/library/save", json={"name": "wipe", "model": model})
    listed = client.get("/api/library/list").json()["entries"]
    assert [(e["name"], e["version"]) for e in listed] == [("reach", 1), ("reach", 2), ("wipe", 1)]
    cup = client.get("/api/library/list", params={"tag": "cup"}).json()["entries"]
    assert [(e["name"], e["version"]) for e in cup] == [("reach", 1)]
    newest = client.get("/api/library/open", params={"name": "reach"}).json()
    first = client.get("/api/library/open", params={"name": "reach", "version": 1}).json()
    assert np.allclose(newest["weights"], moved["weights"])
    assert np.allclose(first["weights"], model["weights"])
    # the library file is an ordinary dmpkit library: what it holds rolls out as in the studio
    lib = Library(db)
    dmp = lib.get("reach", 1)
    goal = [-0.5, -0.3]
    sent = client.post("/api/rollout", json={"model": first, "goal": goal}).json()
    tau = dmp.duration
    exact = dmp.rollout(None, goal, tau, tau / 100, end_time=2 * tau)
    assert np.allclose(sent["y"], exact.y, rtol=1e-5, atol=1e-9)
    assert {e.name for e in lib.query(tag="table")} == {"reach"}
    assert not folder.exists() or not any(folder.iterdir())  # nothing went to the folder


def test_library_bad_input_is_a_4xx_with_a_message(setup):
    client, _, db, model = setup
    before = db.stat().st_size
    cases = [
        ({"name": "", "model": model}, "name"),
        ({"name": "a\nb", "model": model}, "name"),
        ({"name": "x" * 65, "model": model}, "name"),
        ({"name": 3, "model": model}, "name"),
        ({"name": "ok", "tags": [1], "model": model}, "tags"),
        ({"name": "ok", "tags": ["t"] * 50, "model": model}, "tags"),
        ({"name": "ok", "tags": {"a": 1}, "model": model}, "tags"),
        ({"name": "ok", "model": {"format": "nope"}}, "model"),
        ({"name": "ok"}, "model"),
    ]
    for body, word in cases:
        r = client.post("/api/library/save", json=body)
        assert 400 <= r.status_code < 500 and word in r.json()["detail"], (body, r.text)
    r = client.post(
        "/api/library/save", content=b"{nope", headers={"content-type": "application/json"}
    )
    assert r.status_code == 400 and "JSON" in r.json()["detail"]
    r = client.get("/api/library/open", params={"name": "missing"})
    assert r.status_code == 404 and "missing" in r.json()["detail"]
    r = client.get("/api/library/open", params={"name": "missing", "version": 0})
    assert r.status_code == 400
    assert client.get("/api/library/list").json() == {"entries": []}
    assert db.stat().st_size == before


def test_opening_an_entry_the_studio_cannot_show_says_why(setup):
    client, _, db, _ = setup
    t = np.linspace(0, 6, 601)  # three periods
    rhythmic = RhythmicDMP(20).fit(Trajectory(t, np.c_[np.sin(np.pi * t), np.cos(np.pi * t)]))
    Library(db).add("circle", rhythmic)
    r = client.get("/api/library/open", params={"name": "circle"})
    assert r.status_code == 422 and "RhythmicDMP" in r.json()["detail"]


def test_without_library_the_folder_is_used_and_library_endpoints_say_so(tmp_path):
    client = TestClient(studio.create_app(tmp_path))
    assert client.get("/api/config").json() == {"library": False}
    for r in (
        client.get("/api/library/list"),
        client.get("/api/library/open", params={"name": "x"}),
        client.post("/api/library/save", json={"name": "x", "model": {}}),
    ):
        assert r.status_code == 404 and "--library" in r.json()["detail"]
    assert not list(tmp_path.glob("*.db"))


def test_a_file_that_is_not_a_library_is_refused_untouched(tmp_path):
    bad = tmp_path / "notes.db"
    bad.write_text("not a library")
    with pytest.raises(DmpkitError):
        studio.create_app(tmp_path / "models", library=bad)
    assert bad.read_text() == "not a library"


def test_studio_command_takes_a_library():
    from dmpkit.cli import build_parser

    args = build_parser().parse_args(["studio", "--library", "motions.db"])
    assert args.library == "motions.db" and args.folder == "."
    assert build_parser().parse_args(["studio"]).library is None
