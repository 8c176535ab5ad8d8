"""The studio's JSON API (dmpkit.studio.app) through FastAPI's TestClient."""

import json
import socket
import threading

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

pytest.importorskip("fastapi")
pytest.importorskip("httpx")
from fastapi.testclient import TestClient  # noqa: E402

import dmpkit  # noqa: E402
from dmpkit.studio import app as studio  # noqa: E402


def mouse_samples(n=300, seed=0, shift=0.0):
    """An irregularly timed, noisy pointer stroke (like seed 002's mouse recording)."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.004, 0.02, n))
    th = (t - t[0]) / (t[-1] - t[0])
    y = np.c_[np.cos(np.pi * th) * 0.8, np.sin(np.pi * th) * 0.5 + shift]
    y += rng.normal(0, 0.003, y.shape)
    return t.tolist(), y.tolist()


@pytest.fixture
def folder(tmp_path):
    return tmp_path / "models"


@pytest.fixture
def client(folder):
    return TestClient(studio.create_app(folder))


@pytest.fixture
def fitted(client):
    t, y = mouse_samples()
    r = client.post("/api/fit", json={"t": t, "y": y, "n_basis": 30})
    assert r.status_code == 200, r.text
    return r.json()


def test_page_and_script_are_served_without_external_urls(client):
    page = client.get("/")
    js = client.get("/studio.js")
    assert page.status_code == js.status_code == 200
    for text in (page.text, js.text):
        assert "http://" not in text.replace("http://www.w3.org/2000/svg", "")
        assert "https://" not in text
    assert "pointerdown" in js.text and 'id="cv"' in page.text


def test_fit_smooths_resamples_and_fits(fitted):
    demo, out = np.array(fitted["demo"]["y"]), np.array(fitted["rollout"]["y"])
    assert demo.shape == out.shape == (200, 2)
    assert np.allclose(np.diff(fitted["demo"]["t"]), fitted["demo"]["t"][1], atol=1e-6)
    assert fitted["error"] < 0.01 and fitted["smoothing"] > 0
    raw_t, raw_y = mouse_samples()
    assert np.allclose(demo[0], raw_y[0], atol=1e-5) and np.allclose(demo[-1], raw_y[-1], atol=1e-5)
    # the smoothed demonstration is smoother than the raw one (second differences)
    assert (
        np.abs(np.diff(demo, 2, axis=0)).mean() < np.abs(np.diff(np.array(raw_y), 2, axis=0)).mean()
    )


def test_model_endpoint_is_what_dmpkit_load_reads(client, fitted, tmp_path):
    t, y = mouse_samples()
    text = client.post("/api/model", json={"t": t, "y": y, "n_basis": 30}).text
    (tmp_path / "m.json").write_text(text)
    dmp = dmpkit.load(tmp_path / "m.json")
    assert np.allclose(dmp.rollout().y, fitted["rollout"]["y"], atol=1e-5)


def test_rollout_goal_obstacles_and_goal_change(client, fitted):
    m = fitted["model"]
    goal = [-0.5, -0.3]
    r = client.post("/api/rollout", json={"model": m, "goal": goal, "duration": 1.0})
    assert r.status_code == 200
    assert np.allclose(r.json()["y"][-1], goal, atol=0.02)
    free = np.array(r.json()["y"])
    centre = free[len(free) // 3].tolist()
    for kind in ("steering", "potential"):
        obs = [{"kind": kind, "center": centre, "radius": 0.08}]
        y = np.array(
            client.post("/api/rollout", json={"model": m, "goal": goal, "obstacles": obs}).json()[
                "y"
            ]
        )
        assert np.min(np.linalg.norm(y - centre, axis=1)) > 0.08, kind
    body = {"model": m, "goal": goal, "goal_change": {"time": 0.3, "goal": [0.2, -0.6]}}
    y = np.array(client.post("/api/rollout", json=body).json()["y"])
    assert np.allclose(y[-1], [0.2, -0.6], atol=0.03)


def test_export_csv(client, fitted):
    r = client.post("/api/export", json=fitted["demo"])
    lines = r.text.strip().splitlines()
    assert r.headers["content-type"].startswith("text/csv")
    assert lines[0] == "t,y0,y1" and len(lines) == 201


BAD_FIT = [
    ({"t": [0, 1, 2], "y": [[0, 0], [1, 1]]}, "samples"),
    ({"t": [0, 1, 2], "y": [0, 1, 2]}, "shape"),
    ({"t": [0, 1, 2], "y": [[0, 0, 0, 0]] * 3}, "shape"),
    ({"t": [0, 1, 2], "y": [["a", 0]] * 3}, "numeric"),
    ({"t": list(range(30000)), "y": [[0, 0]] * 30000}, "at most"),
    ({"y": [[0, 0]] * 3}, "t is required"),
    ({"t": [0, 0.1, 0.2], "y": [[0, 0], [1, 1], [2, 2]], "n_basis": 100000}, "n_basis"),
    ({"t": [0, 0.1, 0.2], "y": [[0, 0], [1, 1], [2, 2]], "n_basis": 2.5}, "integer"),
    ({"t": [0, 0.1, 0.2], "y": [[0, 0], [1, 1], [2, 2]], "formulation": "x"}, "formulation"),
    ({"t": [0, 0.1, 0.2], "y": [[0, 0], [1, 1], [2, 2]], "smoothing": -1}, "smoothing"),
    ({"t": [0, 0, 0], "y": [[0, 0], [1, 1], [2, 2]]}, "distinct"),
]


@pytest.mark.parametrize(("body", "word"), BAD_FIT)
def test_fit_bad_input_is_a_4xx_with_a_message(client, body, word):
    for url in ("/api/fit", "/api/model"):
        r = client.post(url, json=body)
        assert 400 <= r.status_code < 500, r.text
        assert word in r.json()["detail"]


@pytest.mark.parametrize(
    "url", ["/api/fit", "/api/rollout", "/api/model", "/api/export", "/api/save"]
)
def test_every_post_refuses_nan_non_json_and_huge_bodies(client, url):
    r = client.post(
        url, content=b'{"t": [NaN, 1, 2]}', headers={"content-type": "application/json"}
    )
    assert r.status_code == 400 and "NaN" in r.json()["detail"]
    r = client.post(url, content=b"not json{", headers={"content-type": "application/json"})
    assert r.status_code == 400 and "JSON" in r.json()["detail"]
    r = client.post(url, json=[1, 2])
    assert r.status_code == 400 and "object" in r.json()["detail"]
    big = b'{"t": [' + b"1," * (studio.MAX_BODY // 2) + b"1]}"
    r = client.post(url, content=big, headers={"content-type": "application/json"})
    assert r.status_code == 413 and "larger" in r.json()["detail"]


def test_rollout_bad_input(client, fitted):
    m = fitted["model"]
    cases = [
        ({"goal": [0, 0]}, "model"),
        ({"model": {"format": "nope"}}, "model"),
        ({"model": m, "goal": [0, 0, 0]}, "goal"),
        ({"model": m, "duration": -1}, "duration"),
        ({"model": m, "duration": 1, "dt": 1e-9}, "dt"),
        ({"model": m, "obstacles": [{"kind": "x", "center": [0, 0]}]}, "kind"),
        ({"model": m, "obstacles": [{"center": [0, 0], "radius": -1}]}, "radius"),
        ({"model": m, "obstacles": [{}] * 50}, "obstacles"),
        ({"model": m, "goal_change": {"time": 0.2}}, "goal"),
        ({"model": m, "goal_change": [1]}, "goal_change"),
    ]
    for body, word in cases:
        r = client.post("/api/rollout", json=body)
        assert 400 <= r.status_code < 500, (body, r.text)
        assert word in r.json()["detail"], (body, r.json())
    r = client.post("/api/export", json={"t": [0, 1], "y": [[0, 0]]})
    assert r.status_code == 400


def test_save_open_list_stay_inside_the_folder(client, fitted, folder, tmp_path):
    m = fitted["model"]
    assert client.post("/api/save", json={"name": "reach_1", "model": m}).status_code == 200
    assert client.get("/api/list").json() == {"models": ["reach_1"]}
    opened = client.get("/api/open", params={"name": "reach_1"}).json()
    assert np.allclose(opened["weights"], m["weights"])
    assert dmpkit.load(folder / "reach_1.json").n_basis == 30
    # no overwrite unless asked
    r = client.post("/api/save", json={"name": "reach_1", "model": m})
    assert r.status_code == 409 and "exists" in r.json()["detail"]
    assert '"overwrite": true' in r.json()["detail"]  # the JSON API's spelling, not Python's
    before = {p for p in tmp_path.rglob("*")}
    for name in ["../evil", "/tmp/evil", "a/b", "..", "", "x" * 65, "a.json", None, 3]:
        r = client.post("/api/save", json={"name": name, "model": m})
        assert r.status_code == 400, name
        assert client.get("/api/open", params={"name": str(name)}).status_code in (400, 404)
    assert {p for p in tmp_path.rglob("*")} == before
    assert client.get("/api/open", params={"name": "missing"}).status_code == 404


def test_eight_concurrent_clients_get_their_own_answers(client):
    shifts = [0.1 * k for k in range(8)]
    results = {}

    def work(k):
        t, y = mouse_samples(seed=k, shift=shifts[k])
        fit = client.post("/api/fit", json={"t": t, "y": y, "n_basis": 20}).json()
        goal = [0.3, -0.2 - 0.05 * k]
        out = client.post("/api/rollout", json={"model": fit["model"], "goal": goal}).json()
        results[k] = (fit, out, goal)

    threads = [threading.Thread(target=work, args=(k,)) for k in range(8)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert sorted(results) == list(range(8))
    for k, (fit, out, goal) in results.items():
        _, y = mouse_samples(seed=k, shift=shifts[k])
        assert np.allclose(fit["demo"]["y"][0], y[0], atol=1e-5)  # its own demonstration
        assert np.allclose(out["y"][-1], goal, atol=0.02)  # its own goal


def test_a_second_studio_on_the_same_port_fails_clearly(tmp_path):
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    port = s.getsockname()[1]
    try:
        with pytest.raises(OSError, match="another studio"):
            studio.serve(tmp_path, port=port)
    finally:
        s.close()


def test_studio_command_is_registered():
    from dmpkit.cli import build_parser

    args = build_parser().parse_args(["studio", "--port", "9999", "--folder", "x"])
    assert args.port == 9999 and args.folder == "x"


def test_import_without_fastapi_names_the_extra():
    import subprocess
    import sys

    code = "import sys; sys.modules['fastapi'] = None\nimport dmpkit.studio"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode != 0 and 'the "studio" extra' in r.stderr
    # and the dmpkit command still works, without the studio command
    code = (
        "import sys; sys.modules['fastapi'] = None\nfrom dmpkit.cli import main; main(['--help'])"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert "study" in r.stdout and "studio" not in r.stdout.replace("study", "")


# --- every bad body is a 4xx JSON reply; no request ever gets a bare 500 ------------------

SMOOTH = {"t": [0, 0.1, 0.2, 0.3], "y": [[0, 0], [1, 1], [2, 2], [3, 3]]}
HUGE = 10**400  # a JSON integer beyond any float


@pytest.mark.parametrize(
    ("url", "body", "word"),
    [
        ("/api/fit", {**SMOOTH, "t": [HUGE] * 4}, "t"),
        ("/api/fit", {**SMOOTH, "y": [[HUGE, 0]] * 4}, "y"),
        ("/api/fit", {**SMOOTH, "n_basis": HUGE}, "n_basis"),
        ("/api/fit", {**SMOOTH, "smoothing": HUGE}, "smoothing"),
        ("/api/fit", {**SMOOTH, "samples": -HUGE}, "samples"),
        ("/api/model", {**SMOOTH, "points": HUGE}, "points"),
        ("/api/export", {"t": [HUGE, 1], "y": [[0, 0], [1, 1]]}, "t"),
    ],
)
def test_huge_integers_are_a_4xx_naming_the_field(client, url, body, word):
    r = client.post(url, json=body)
    assert 400 <= r.status_code < 500, r.text
    assert word in r.json()["detail"] and len(r.json()["detail"]) < 200


def test_huge_integers_in_rollout_fields_and_model_fields(client, fitted):
    m = fitted["model"]
    for body in [
        {"model": m, "goal": [HUGE, 0]},
        {"model": m, "start": [0, -HUGE]},
        {"model": m, "duration": HUGE},
        {"model": m, "dt": HUGE},
        {"model": m, "end_time": HUGE},
        {"model": m, "obstacles": [{"center": [HUGE, 0], "radius": 0.1}]},
        {"model": m, "obstacles": [{"center": [0, 0], "radius": HUGE}]},
        {"model": m, "goal_change": {"time": HUGE, "goal": [0, 0]}},
    ]:
        r = client.post("/api/rollout", json=body)
        assert 400 <= r.status_code < 500, (body, r.text)
        assert r.json()["detail"]
    for path in [("weights",), ("hyperparameters", "alpha"), ("defaults", "duration")]:
        bad = json.loads(json.dumps(m))
        where = bad
        for k in path[:-1]:
            where = where[k]
        where[path[-1]] = [[HUGE, 0]] * 30 if path == ("weights",) else HUGE
        for url in ("/api/rollout", "/api/save", "/api/library/save"):
            r = client.post(url, json={"model": bad, "name": "x"})
            assert 400 <= r.status_code < 500, (path, url, r.text)
            assert r.json()["detail"]


@pytest.mark.parametrize("url", ["/api/fit", "/api/rollout", "/api/export", "/api/save"])
def test_deeply_nested_bodies_and_giant_integers_are_a_400(client, url):
    for text in [
        "[" * 1000 + "]" * 1000,  # 2 kB; json.loads raises RecursionError
        '{"t": ' + "[" * 100000 + "]" * 100000 + "}",
        '{"t": ' + "[" * 200 + "1" + "]" * 200 + ', "y": [[0, 0]]}',
        '{"model": {"weights": ' + "[" * 500 + "]" * 500 + "}}",
        '{"t": [' + "9" * 5000 + "]}",  # beyond Python's 4300-digit int conversion limit
    ]:
        r = client.post(url, content=text.encode(), headers={"content-type": "application/json"})
        assert r.status_code == 400, (text[:40], r.text)
        assert r.json()["detail"]


def test_depth_skips_brackets_inside_strings():
    assert studio._depth(b'{"a": [[1], {"b": "[[[[[[\\"]]"}]}') == 3
    assert studio._depth(b"[]") == 1 and studio._depth(b"1") == 0


def test_a_bug_is_a_logged_json_500_and_the_connection_stays_open(tmp_path, caplog):
    """A live server: a bad body and an internal error each get a JSON reply on the same
    keep-alive connection (an exception reaching uvicorn made it close the connection)."""
    import http.client
    import json as json_

    import uvicorn

    app = studio.create_app(tmp_path)

    def boom():
        raise ZeroDivisionError("a bug")

    app.add_api_route("/api/boom", boom, methods=["GET"])
    sock = studio.listening_socket()
    sock.bind(("127.0.0.1", 0))
    sock.listen(8)
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    try:
        for _ in range(200):
            if server.started:
                break
            threading.Event().wait(0.02)
        conn = http.client.HTTPConnection("127.0.0.1", sock.getsockname()[1], timeout=10)
        conn.request("GET", "/api/config")
        assert conn.getresponse().read() == b'{"library":false}'
        first = conn.sock
        body = '{"t": [' + "1" + "0" * 400 + ', 1], "y": [[0, 0], [1, 1]]}'
        head = {"content-type": "application/json"}
        with caplog.at_level("ERROR", logger="dmpkit.studio"):
            for method, url, data, status in [
                ("POST", "/api/export", body, 400),
                ("POST", "/api/fit", "[" * 1000 + "]" * 1000, 400),
                ("GET", "/api/boom", None, 500),
                ("POST", "/api/save", '{"name": "a", "model": {}, "overwrite": "no"}', 400),
            ]:
                conn.request(method, url, body=data, headers=head)
                r = conn.getresponse()
                reply = json_.loads(r.read())
                assert r.status == status and reply["detail"], (url, reply)
                assert r.getheader("connection") != "close" and conn.sock is first
        assert reply != {"detail": "internal error"}
        assert "ZeroDivisionError: a bug" in caplog.text  # the bug's traceback is logged
        conn.close()
    finally:
        server.should_exit = True
        thread.join(10)
        sock.close()


# --- replies are strict JSON: no NaN or Infinity ------------------------------------------


def strict(text):
    def refuse(name):
        raise AssertionError(f"non-finite JSON constant {name} in a reply")

    return json.loads(text, parse_constant=refuse)


def test_huge_coordinates_are_refused_naming_the_field(client):
    t, y = mouse_samples()
    y = np.array(y)
    for scale in (1e300, 1e150):
        r = client.post("/api/fit", json={"t": t, "y": (y * scale).tolist()})
        assert r.status_code == 400 and "y" in r.json()["detail"], r.text
        assert "1e+100" in r.json()["detail"]
    r = client.post("/api/export", json={"t": [0, 1], "y": [[0, 1e300], [1, 1]]})
    assert r.status_code == 400 and "y" in r.json()["detail"]


@pytest.fixture(scope="module")
def shared_client(tmp_path_factory):
    return TestClient(studio.create_app(tmp_path_factory.mktemp("models")))


@settings(max_examples=12, deadline=None)
@given(exponent=st.integers(-300, 308))
@example(exponent=300)
@example(exponent=100)  # failed once: the bound was taken as exponent <= 99
def test_every_fit_reply_is_strict_json(shared_client, exponent):
    """Any accepted scale of coordinates gives a fit whose reply a browser's JSON.parse
    reads (the reply of a fit of y * 1e300 contained "error":Infinity)."""
    client = shared_client
    t, y = mouse_samples(n=60)
    scaled = np.array(y) * 10.0**exponent
    body = {"t": t, "y": scaled.tolist(), "n_basis": 10}
    # the studio accepts coordinates up to 1e100 in magnitude (whether 10^100 times the
    # mouse's samples passes depends on their largest one, seen below 1: decided by it)
    accepted = bool(np.abs(scaled).max() <= 1e100)
    for url in ("/api/fit", "/api/model"):
        r = client.post(url, json=body)
        assert r.status_code in (200, 422) if accepted else r.status_code == 400, r.text
        reply = strict(r.text)
        if r.status_code == 200 and url == "/api/fit":
            assert np.isfinite(reply["error"])


def test_strict_dumps_refuses_non_finite_numbers():
    from dmpkit.studio import compute

    with pytest.raises(ValueError):
        compute.dumps({"error": float("inf")})


# --- booleans must be JSON booleans -------------------------------------------------------


def test_save_overwrite_must_be_a_json_boolean(client, fitted, folder):
    m = fitted["model"]
    assert client.post("/api/save", json={"name": "keep", "model": m}).status_code == 200
    before = (folder / "keep.json").read_text()
    other = client.post("/api/fit", json={**SMOOTH, "n_basis": 5}).json()["model"]
    for flag in ["false", "true", "yes", 0, 1, None, [True]]:
        r = client.post("/api/save", json={"name": "keep", "model": other, "overwrite": flag})
        assert r.status_code == 400 and "overwrite" in r.json()["detail"], (flag, r.text)
        assert (folder / "keep.json").read_text() == before
    r = client.post("/api/save", json={"name": "keep", "model": other, "overwrite": False})
    assert r.status_code == 409 and (folder / "keep.json").read_text() == before
    r = client.post("/api/save", json={"name": "keep", "model": other, "overwrite": True})
    assert r.status_code == 200 and dmpkit.load(folder / "keep.json").n_basis == 5
