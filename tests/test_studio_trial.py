"""The studio defects a new-user trial found, each checked where it was seen: the JSON API
(TestClient), the command line, and the page in Debian's chromium (skipped, with the reason,
without Playwright or /usr/bin/chromium; as tests/test_studio_browser.py)."""

import json
import re
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("httpx")
from fastapi.testclient import TestClient  # noqa: E402
from test_studio_api import mouse_samples  # noqa: E402

import dmpkit  # noqa: E402
from dmpkit import DMP, RhythmicDMP  # noqa: E402
from dmpkit.errors import InvalidInputError  # noqa: E402
from dmpkit.studio import app as studio  # noqa: E402
from dmpkit.studio import compute  # noqa: E402
from dmpkit.trajectory import Trajectory  # noqa: E402

CHROMIUM = Path("/usr/bin/chromium")


@pytest.fixture
def folder(tmp_path):
    return tmp_path / "models"


@pytest.fixture
def client(folder):
    return TestClient(studio.create_app(folder))


@pytest.fixture
def m(client):
    t, y = mouse_samples()
    r = client.post("/api/fit", json={"t": t, "y": y, "n_basis": 30})
    assert r.status_code == 200, r.text
    return r.json()["model"]


def trial_dmp():
    """The trial's DMP: t = linspace(0, 1.2, 300), y = (cos 3t, sin 2t); start (1, 0)."""
    t = np.linspace(0, 1.2, 300)
    return DMP(30).fit(Trajectory(t, np.c_[np.cos(3 * t), np.sin(2 * t)]))


# --- 1. save never replaces a file without being asked, nor one that is not a model ------


def test_save_refuses_an_existing_model_with_409_and_replaces_it_only_when_asked(client, m, folder):
    other = dict(m, weights=(np.array(m["weights"]) * 0.5).tolist())
    assert client.post("/api/save", json={"name": "demo1", "model": m}).json() == {
        "saved": "demo1.json"
    }
    before = (folder / "demo1.json").read_text()
    r = client.post("/api/save", json={"name": "demo1", "model": other})
    assert r.status_code == 409, r.text
    detail = r.json()["detail"]
    assert (
        "demo1.json" in detail and '"overwrite": true' in detail and "overwrite=True" not in detail
    )
    assert (folder / "demo1.json").read_text() == before
    r = client.post("/api/save", json={"name": "demo1", "model": other, "overwrite": True})
    assert r.status_code == 200
    assert np.allclose(dmpkit.load(folder / "demo1.json").weights, other["weights"])


@pytest.mark.parametrize(
    "content",
    [
        '{"my": "data"}\n',  # the trial's calib.json
        '{"t": [0, 1], "y": [[0, 0], [1, 1]]}',  # a demonstration, not a model
        '{"format": "other.tool", "version": 1}',
        "not json at all",
        "",
        ' {"weights": [], "format": "dmpkit.dmp"}',  # not how dmpkit.save begins a file
    ],
)
def test_save_never_replaces_a_file_that_is_not_a_model_even_with_overwrite(
    client, m, folder, content
):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "calib.json").write_text(content)
    for overwrite in (False, True):
        r = client.post("/api/save", json={"name": "calib", "model": m, "overwrite": overwrite})
        assert r.status_code == 422, r.text
        assert "calib.json" in r.json()["detail"] and "not a dmpkit model" in r.json()["detail"]
        assert (folder / "calib.json").read_text() == content


def test_save_never_replaces_a_folder_named_like_a_model(client, m, folder):
    (folder / "sub.json").mkdir(parents=True)
    r = client.post("/api/save", json={"name": "sub", "model": m, "overwrite": True})
    assert r.status_code == 422 and "sub.json" in r.json()["detail"]
    assert (folder / "sub.json").is_dir()


def test_any_dmpkit_model_file_may_be_replaced_when_asked(client, m, folder):
    t = np.linspace(0, 6, 601)

    rhythmic = RhythmicDMP(10).fit(Trajectory(t, np.c_[np.sin(np.pi * t), np.cos(np.pi * t)]))
    dmpkit.save(rhythmic, folder / "loop.json")
    r = client.post("/api/save", json={"name": "loop", "model": m})
    assert r.status_code == 409
    r = client.post("/api/save", json={"name": "loop", "model": m, "overwrite": True})
    assert r.status_code == 200 and isinstance(dmpkit.load(folder / "loop.json"), DMP)


# --- 2. an absurd rollout is a 422, never a 200 ------------------------------------------


@pytest.mark.parametrize("integrator", ["heun", "runner"])
def test_potential_field_over_the_start_never_answers_an_absurd_movement(client, integrator):
    """The trial: a potential field over the start answered 200 ending at (-28.7, 832.7)
    (runner: (-62, 1840)) for a movement of extent 2. Either the rollout stays near the
    movement (after a fix of the coupling) or it is a 422 that says it diverged."""
    dmp = trial_dmp()
    body = {
        "model": dmp.to_dict(),
        "obstacles": [{"kind": "potential", "center": [1, 0], "radius": 0.3}],
        "integrator": integrator,
    }
    r = client.post("/api/rollout", json=body)
    if r.status_code == 200:
        y = np.array(r.json()["y"])
        lo = np.minimum(dmp.start, dmp.goal) - studio.BOX_EXTENTS * dmp.extent
        hi = np.maximum(dmp.start, dmp.goal) + studio.BOX_EXTENTS * dmp.extent
        assert np.all((y >= lo) & (y <= hi)), y[-1]
    else:
        assert r.status_code == 422, r.text
        assert "diverged" in r.json()["detail"]


def test_a_rollout_leaving_the_box_or_not_finite_is_a_422(client, m, monkeypatch):
    real = compute.coupled_rollout
    goal = [-0.5, -0.3]
    assert client.post("/api/rollout", json={"model": m, "goal": goal}).status_code == 200
    for damage, word in [
        (lambda y: y * 1e4, "100 times"),  # extent ~1.6: thousands of extents away
        (lambda y: np.where(np.arange(len(y))[:, None] == 150, np.inf, y), "infinite"),
        (lambda y: y + np.array([0.0, 1e300]), "diverged"),
    ]:

        def broken(*args, damage=damage, **kwargs):
            t, y = real(*args, **kwargs)
            return t, damage(y)

        monkeypatch.setattr(compute, "coupled_rollout", broken)
        r = client.post("/api/rollout", json={"model": m, "goal": goal})
        assert r.status_code == 422 and "diverged" in r.json()["detail"], r.text
        assert word in r.json()["detail"]
        json.loads(r.text)  # still a JSON reply


def test_a_far_goal_is_not_refused(client, m):
    """The box is around the demonstration and the requested start and goals: a goal 50
    extents away (a long reach) still rolls out."""
    goal = [80.0, -40.0]
    r = client.post("/api/rollout", json={"model": m, "goal": goal})
    assert r.status_code == 200 and np.allclose(r.json()["y"][-1], goal, atol=0.5)
    change = {"time": 0.3, "goal": [-60.0, 50.0]}
    r = client.post("/api/rollout", json={"model": m, "goal": goal, "goal_change": change})
    assert r.status_code == 200 and np.allclose(r.json()["y"][-1], change["goal"], atol=1.0)


def test_goal_change_rollouts_are_checked_too(client, monkeypatch):
    dmp = trial_dmp()
    real = DMP.runner

    class Wild:  # a runner whose steps run away (what a diverging coupling does)
        def __init__(self, inner):
            self.inner, self.k = inner, 0

        def __setattr__(self, key, value):
            if key == "goal":
                self.inner.goal = value
            else:
                object.__setattr__(self, key, value)

        def step(self, dt):
            s = self.inner.step(dt)
            self.k += 1
            return type("S", (), {"t": s.t, "y": s.y * (1.2**self.k)})

    monkeypatch.setattr(DMP, "runner", lambda self, *a, **k: Wild(real(self, *a, **k)))
    body = {"model": dmp.to_dict(), "goal_change": {"time": 0.5, "goal": [0.0, 0.5]}}
    r = client.post("/api/rollout", json=body)
    assert r.status_code == 422 and "diverged" in r.json()["detail"], r.text


# --- 3. the command line: port range, a file given as the folder ---------------------------


def run_cli(argv, capsys):
    from dmpkit.cli import main

    with pytest.raises(SystemExit) as exc:
        main(argv)
    return exc.value.code, capsys.readouterr().err


@pytest.mark.parametrize("port", ["99999", "0", "-1", "65536", "eighty"])
def test_a_port_outside_1_65535_is_a_usage_error(port, capsys):
    code, err = run_cli(["studio", "--port", port], capsys)
    assert code == 2 and "argument --port" in err and "1..65535" in err
    assert "Traceback" not in err and "OverflowError" not in err


def test_a_file_as_the_folder_is_a_usage_error_saying_so(tmp_path, capsys):
    f = tmp_path / "notes.txt"
    f.write_text("mine")
    code, err = run_cli(["studio", "--folder", str(f)], capsys)
    assert code == 2 and "is a file, not a folder" in err and "Errno" not in err
    code, err = run_cli(["studio", "--folder", str(f / "sub")], capsys)
    assert code == 2 and "notes.txt" in err and "is a file" in err
    assert f.read_text() == "mine"
    for bad in (f, f / "sub"):  # the same from Python
        with pytest.raises(InvalidInputError, match="is a file|a file"):
            studio.create_app(bad)
    with pytest.raises(InvalidInputError, match="65535"):
        studio.serve(tmp_path, port=99999)


def test_the_folder_default_is_documented(capsys):
    from dmpkit.cli import build_parser

    assert build_parser().parse_args(["studio"]).folder == "."
    with pytest.raises(SystemExit):
        build_parser().parse_args(["studio", "--help"])
    assert "current directory" in capsys.readouterr().out
    doc = (Path(__file__).parents[1] / "docs" / "studio.md").read_text()
    assert "current directory" in doc


# --- 4. validation errors are one message naming the field --------------------------------


def test_a_bad_query_parameter_is_one_message_naming_it(tmp_path):
    client = TestClient(studio.create_app(tmp_path / "m", library=tmp_path / "lib.db"))
    for version in ("abc", "1.5", "-2", "0", "", "9" * 400):
        r = client.get("/api/library/open", params={"name": "wave", "version": version})
        assert r.status_code == 400, (version, r.text)
        detail = r.json()["detail"]
        assert isinstance(detail, str) and "version" in detail and len(detail) < 200, detail
    # the handler for what FastAPI validates itself (a typed parameter) says the same
    app = studio.create_app(tmp_path / "m2")

    def typed(count: int):
        return {"count": count}

    app.add_api_route("/api/typed", typed, methods=["GET"])
    r = TestClient(app).get("/api/typed", params={"count": "many"})
    assert r.status_code == 400
    detail = r.json()["detail"]  # pydantic's wording of the reason may change: not compared
    assert isinstance(detail, str) and detail.startswith("count: ") and "'many'" in detail


def test_fastapi_validation_errors_become_one_message():
    errors = [
        {
            "type": "int_parsing",
            "loc": ("query", "version"),
            "msg": "Input should be a valid integer, unable to parse string as an integer",
            "input": "abc",
        },  # fmt: skip
        {"type": "missing", "loc": ("query", "name"), "msg": "Field required", "input": None},
    ]
    text = studio._validation_message(errors)
    assert text.startswith("version: Input should be a valid integer") and "'abc'" in text
    assert "1 more" in text


# --- 5. unknown keys are refused on every endpoint ----------------------------------------


def test_unknown_keys_are_a_422_naming_them_on_every_endpoint(tmp_path):
    db = tmp_path / "lib.db"
    client = TestClient(studio.create_app(tmp_path / "m", library=db))
    t, y = mouse_samples()
    fit = {"t": t, "y": y, "n_basis": 30}
    model = client.post("/api/fit", json=fit).json()["model"]
    bodies = {
        "/api/fit": fit,
        "/api/model": fit,
        "/api/rollout": {"model": model},
        "/api/export": {"t": [0, 1], "y": [[0, 0], [1, 1]]},
        "/api/save": {"name": "x", "model": model},
        "/api/library/save": {"name": "wave", "model": model},
    }
    for url, body in bodies.items():
        assert client.post(url, json=body).status_code == 200, url  # the known keys work
    assert client.get("/api/library/list").json()["entries"][0]["version"] == 1
    for url, body in bodies.items():
        for extra in ({"version": 1}, {"Goal": [0, 0], "n_basis_": 3}):
            r = client.post(url, json={**body, **extra})
            assert r.status_code == 422, (url, r.text)
            assert all(repr(k) in r.json()["detail"] for k in extra), (url, r.json())
    # the trial: "version": 1 in a library save added version 2 (5 there); nothing is added
    assert [e["version"] for e in client.get("/api/library/list").json()["entries"]] == [1]
    assert sorted(p.name for p in (tmp_path / "m").iterdir()) == ["x.json"]
    # nested objects too: a misspelt obstacle radius is not a radius of 0
    for extra, word in [
        ({"obstacles": [{"center": [0, 0], "radus": 0.2}]}, "obstacles[0]"),
        ({"goal_change": {"time": 0.2, "goal": [0, 0], "when": 1}}, "goal_change"),
    ]:
        r = client.post("/api/rollout", json={"model": model, **extra})
        assert r.status_code == 422 and word in r.json()["detail"], r.text
    r = client.post("/api/fit", json={**fit, "k" * 10000: 1})
    assert r.status_code == 422 and len(r.json()["detail"]) < 300


# --- 6. the list holds only what opens ------------------------------------------------------


def test_list_holds_only_models_that_open(client, m, folder):
    assert client.post("/api/save", json={"name": "reach", "model": m}).status_code == 200
    (folder / "big.json").write_text(json.dumps({"data": list(range(1000))}))
    (folder / "calib.json").write_text('{"my": "data"}')
    (folder / "empty.json").write_text("")
    (folder / "dir.json").mkdir()
    t = np.linspace(0, 6, 601)
    rhythmic = RhythmicDMP(10).fit(Trajectory(t, np.c_[np.sin(np.pi * t), np.cos(np.pi * t)]))
    dmpkit.save(rhythmic, folder / "loop.json")  # a model, but not one the studio draws
    dmpkit.save(trial_dmp(), folder / "wave.json")
    listed = client.get("/api/list").json()["models"]
    assert listed == ["reach", "wave"]
    for name in listed:
        assert client.get("/api/open", params={"name": name}).status_code == 200
    for name in ("big", "calib", "empty", "dir", "loop"):
        assert client.get("/api/open", params={"name": name}).status_code in (404, 422)


# --- 7. the page's help text says what the keys do -----------------------------------------


def test_the_help_text_matches_the_buttons(client):
    page = client.get("/").text
    help_line = re.search(r"Draw with the mouse:(.*?)</div>", page).group(1)
    for key in "RSD":
        button = re.search(rf'<button id="b{key}">{key} (\w+)</button>', page).group(1)
        assert f"<b>{key}</b> {button}" in help_line, (key, button, help_line)
    assert "save (learn)" not in page
    assert '<button id="bSave">save</button>' in page


# --- the page in a browser ---------------------------------------------------------------


@pytest.fixture(scope="module")
def browser_page(tmp_path_factory):
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    if not CHROMIUM.exists():
        print(f"test_studio_trial: browser tests skipped, {CHROMIUM} is absent")
        pytest.skip(f"{CHROMIUM} is absent (Debian package chromium)")
    import uvicorn

    folder = tmp_path_factory.mktemp("pagetest")
    sock = studio.listening_socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    srv = uvicorn.Server(uvicorn.Config(studio.create_app(folder), log_level="warning"))
    th = threading.Thread(target=srv.run, kwargs={"sockets": [sock]}, daemon=True)
    th.start()
    for _ in range(100):
        if srv.started:
            break
        time.sleep(0.05)
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": 1000, "height": 700})
        page.goto(f"http://127.0.0.1:{port}/")
        page.wait_for_load_state("load")
        yield page, folder
        browser.close()
    srv.should_exit = True
    th.join(5)


def draw_and_learn(page, height):
    """R, a half-circle stroke of the given height with the mouse, S; waits for the fit."""
    page.evaluate("document.activeElement.blur()")  # keys typed into the name field do nothing
    page.keyboard.press("d")
    page.keyboard.press("r")
    th = np.linspace(0, 1, 40)
    stroke = np.c_[np.cos(np.pi * th) * 0.9, np.sin(np.pi * th) * height]

    def screen(x, y):
        return page.evaluate(
            """([x, y]) => { const s = document.getElementById('cv'); const p = s.createSVGPoint();
            p.x = x; p.y = -y; const q = p.matrixTransform(s.getScreenCTM()); return [q.x, q.y]; }""",
            [x, y],
        )

    page.mouse.move(*screen(*stroke[0]))
    page.mouse.down()
    for q in stroke[1:]:
        page.mouse.move(*screen(*q))
        page.wait_for_timeout(8)
    page.mouse.up()
    page.keyboard.press("s")
    page.wait_for_function("document.getElementById('fit').getAttribute('d')")
    page.wait_for_function("!pending && !again")
    return page.evaluate("model")


def click_save(page, expect):
    page.evaluate("document.getElementById('msg').textContent = ''")
    page.click("#bSave")
    page.wait_for_function("document.getElementById('msg').textContent !== ''")
    text = page.text_content("#msg")
    assert text.startswith(expect), text
    return text


def test_the_page_asks_before_replacing_a_model_and_never_replaces_other_files(browser_page):
    page, folder = browser_page
    dialogs, answer = [], {"accept": False}

    def on_dialog(dialog):
        dialogs.append((dialog.type, dialog.message))
        dialog.accept() if answer["accept"] else dialog.dismiss()

    page.on("dialog", on_dialog)
    try:
        page.fill("#name", "demo1")
        first = draw_and_learn(page, 0.6)
        click_save(page, "saved demo1.json")
        assert dialogs == []  # a new name: no question
        saved = (folder / "demo1.json").read_text()
        second = draw_and_learn(page, -0.4)
        assert not np.allclose(first["weights"], second["weights"])
        click_save(page, "not saved")  # asked, and the user said no
        assert dialogs == [("confirm", "demo1.json exists in the studio folder. Replace it?")]
        assert (folder / "demo1.json").read_text() == saved
        answer["accept"] = True
        click_save(page, "replaced demo1.json")  # asked again, and the user said yes
        assert len(dialogs) == 2
        assert np.allclose(dmpkit.load(folder / "demo1.json").weights, second["weights"])
        # a file that is not a model: no question, the server's refusal shown, file kept
        (folder / "calib.json").write_text('{"my": "data"}\n')
        page.fill("#name", "calib")
        text = click_save(page, "422")
        assert "calib.json" in text and "not a dmpkit model" in text and len(dialogs) == 2
        assert (folder / "calib.json").read_text() == '{"my": "data"}\n'
        assert "calib" not in page.text_content("#entries")
    finally:
        page.remove_listener("dialog", on_dialog)


def test_the_page_shows_why_a_rollout_was_refused(browser_page, monkeypatch):
    page, _ = browser_page
    draw_and_learn(page, 0.6)
    real = compute.coupled_rollout

    def diverging(*args, **kwargs):  # what a coupling blowing up returned (see above)
        t, y = real(*args, **kwargs)
        return t, y + np.linspace(0, 1000, len(t))[:, None]

    monkeypatch.setattr(compute, "coupled_rollout", diverging)
    page.click("#bObs")
    page.wait_for_function("document.getElementById('msg').textContent.includes('diverged')")
    assert page.text_content("#msg").startswith("422: the movement diverged")
    assert not page.get_attribute("#fit", "d")  # no stale path drawn beside the refusal
    monkeypatch.setattr(compute, "coupled_rollout", real)
    page.evaluate("obstacles = []; rollout()")
    page.wait_for_function("document.getElementById('fit').getAttribute('d')")
    assert page.text_content("#msg") == ""


@pytest.mark.parametrize(
    "text",
    ['{"format": "dmpkit.nonsense"} my notes', ' {"format": "dmpkit.dmp", "my": "data"}'],
)
def test_save_never_replaces_a_file_that_only_begins_like_a_model(tmp_path, text):
    # the marker alone decided: both files were replaced with "overwrite": true
    client = TestClient(studio.create_app(tmp_path))
    t = np.linspace(0.0, 1.0, 60)
    fitted = client.post("/api/fit", json={"t": t.tolist(), "y": np.stack([t, t * t], 1).tolist()})
    (tmp_path / "notes.json").write_text(text)
    r = client.post(
        "/api/save", json={"name": "notes", "model": fitted.json()["model"], "overwrite": True}
    )
    assert r.status_code == 422 and "notes.json" in r.json()["detail"], r.text
    assert (tmp_path / "notes.json").read_text() == text
