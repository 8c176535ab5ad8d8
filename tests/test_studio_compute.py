"""The studio's server-side computation (dmpkit.studio.compute) and what the API sends."""

import json
import socket

import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("httpx")
from fastapi.testclient import TestClient  # noqa: E402
from test_studio_api import mouse_samples  # noqa: E402

from dmpkit import DMP  # noqa: E402
from dmpkit.studio import app as studio  # noqa: E402
from dmpkit.studio import compute  # noqa: E402
from dmpkit.trajectory import Trajectory  # noqa: E402


@pytest.fixture(scope="module")
def dmp():
    t, y = mouse_samples()
    return studio._fit({"t": t, "y": y, "n_basis": 30})[0]


def _obstacles(dmp, kind, frac, radius, offset=(0.0, 0.0), dims=2):
    free = dmp.rollout()
    centre = free.y[int(frac * (len(free.y) - 1))] + np.asarray(offset)[:dims]
    body = {"obstacles": [{"kind": kind, "center": centre.tolist(), "radius": radius}]}
    return studio._obstacles(body, dims, dmp.extent), centre


# obstacles on or beside the path, away from the goal (where tiny differences are not amplified)
PLACES = [(0.5, 0.05, (0, 0)), (0.35, 0.1, (0, 0.03)), (0.65, 0.1, (0, -0.05)), (0.5, 0.2, (0, 0))]


@pytest.mark.parametrize("kind", ["steering", "potential"])
@pytest.mark.parametrize(("frac", "radius", "offset"), PLACES)
def test_runner_integrator_is_the_runner(dmp, kind, frac, radius, offset):
    """Superposition with the coupling held over each step = stepping a Runner."""
    obs, _ = _obstacles(dmp, kind, frac, radius, offset)
    goal = np.array([-0.5, -0.3])
    tau = dmp.duration
    ref = dmp.rollout(None, goal, tau, tau / 100, end_time=2 * tau, couplings=obs)
    t, y = compute.coupled_rollout(dmp, dmp.start, goal, tau, tau / 100, 2 * tau, obs, "runner")
    assert np.array_equal(t, ref.t)
    assert np.allclose(y, ref.y, rtol=0, atol=1e-9 * dmp.extent)


def test_runner_integrator_in_3d():
    tt = np.linspace(0, 1, 101)
    dmp = DMP(20).fit(Trajectory(tt, np.c_[tt, np.sin(np.pi * tt), tt**2]))
    c = dmp.rollout().y[50] + 0.02
    body = {
        "obstacles": [
            {"kind": "steering", "center": c.tolist(), "radius": 0.05},
            {"kind": "potential", "center": (c + 0.1).tolist(), "radius": 0.05},
        ]
    }
    obs = studio._obstacles(body, 3, dmp.extent)
    ref = dmp.rollout(None, None, 1.0, 0.01, end_time=2.0, couplings=obs)
    _, y = compute.coupled_rollout(dmp, dmp.start, dmp.goal, 1.0, 0.01, 2.0, obs, "runner")
    assert np.allclose(y, ref.y, rtol=0, atol=1e-9)


TOLERANCE = 0.01  # of the extent: the studio's path vs a 1 kHz runner's (docs/studio.md)


@pytest.mark.parametrize("kind", ["steering", "potential"])
def test_studio_path_within_tolerance_of_a_1khz_runner(dmp, kind):
    """At the page's grid (duration/100) the default integrator stays within 1 % of the
    extent of the path a runner stepping at 1 kHz takes, and closer than the runner's own
    step on that grid."""
    tau = dmp.duration
    worse = 0
    for frac, radius, offset in PLACES:
        obs, _ = _obstacles(dmp, kind, frac, radius, offset)
        fine_t, fine = compute.coupled_rollout(
            dmp, dmp.start, dmp.goal, tau, 1e-3, 2 * tau, obs, "runner"
        )
        devs = {}
        for integrator in compute.INTEGRATORS:
            t, y = compute.coupled_rollout(
                dmp, dmp.start, dmp.goal, tau, tau / 100, 2 * tau, obs, integrator
            )
            ref = np.stack([np.interp(t, fine_t, fine[:, d]) for d in range(2)], 1)
            devs[integrator] = np.max(np.abs(y - ref)) / dmp.extent
        assert devs["heun"] < TOLERANCE, (frac, radius, devs)
        worse += devs["heun"] > devs["runner"]
    assert worse == 0


def test_the_api_rollout_uses_the_default_integrator_and_keeps_clear(dmp, tmp_path):
    client = TestClient(studio.create_app(tmp_path))
    model = json.loads(json.dumps(dmp.to_dict()))
    for kind in ("steering", "potential"):
        obs, centre = _obstacles(dmp, kind, 0.5, 0.1)
        body = {
            "model": model,
            "obstacles": [{"kind": kind, "center": centre.tolist(), "radius": 0.1}],
        }
        r = client.post("/api/rollout", json=body)
        tau = dmp.duration
        _, y = compute.coupled_rollout(dmp, dmp.start, dmp.goal, tau, tau / 100, 2 * tau, obs)
        sent = np.array(r.json()["y"])
        assert np.allclose(sent, y, rtol=1e-5, atol=1e-6 * dmp.extent)
        assert np.min(np.linalg.norm(sent - centre, axis=1)) > 0.1
        r = client.post("/api/rollout", json=dict(body, integrator="euler"))
        assert r.status_code == 400 and "integrator" in r.json()["detail"]


@pytest.fixture
def client(tmp_path):
    return TestClient(studio.create_app(tmp_path / "models"))


def test_curves_are_sent_with_six_significant_digits(client, dmp):
    model = json.loads(json.dumps(dmp.to_dict()))
    r = client.post("/api/rollout", json={"model": model, "goal": [-0.5, -0.3]})
    text = r.text
    assert " " not in text
    positions = text[text.index('"y":') + 4 : -1]
    numbers = [s for s in positions.replace("[", ",").replace("]", ",").split(",") if s]
    digits = [
        len(s.split(":")[-1].lstrip("-").replace(".", "").lstrip("0").split("e")[0])
        for s in numbers
    ]
    assert max(digits) <= 6
    exact = dmp.rollout(
        None, [-0.5, -0.3], dmp.duration, dmp.duration / 100, end_time=2 * dmp.duration
    )
    sent = r.json()
    assert np.allclose(sent["t"], exact.t, rtol=0, atol=1e-6)  # times to 1 us
    assert np.allclose(sent["y"], exact.y, rtol=5e-6, atol=1e-12)
    assert len(sent["t"]) == 201  # the page's resolution: duration / 100 to twice the duration


def test_array_json_refuses_nan():
    with pytest.raises(ValueError, match="NaN"):
        compute.array_json(np.array([[0.0, np.nan]]))
    assert json.loads(compute.array_json(np.array([[1.0, -2.5e-7]]))) == [[1.0, -2.5e-7]]


def test_a_1000_sample_fit_sends_the_page_resolution_and_full_resolution_on_request(client):
    t, y = mouse_samples(n=1000)
    body = {"t": t, "y": y, "n_basis": 30, "samples": 1000}
    fit = client.post("/api/fit", json=body).json()
    assert len(fit["rollout"]["t"]) == len(fit["demo"]["t"]) == studio.DRAW_POINTS
    assert fit["demo"]["t"][0] == 0 and fit["demo"]["t"][-1] == pytest.approx(
        t[-1] - t[0], abs=1e-6
    )
    assert fit["error"] < 0.01
    full = client.post("/api/fit", json=dict(body, points=5000)).json()
    assert len(full["demo"]["t"]) == 1000
    # the drawn samples are a subset of the full demonstration
    idx = compute.decimate(1000, studio.DRAW_POINTS)
    assert np.allclose(np.array(full["demo"]["y"])[idx], fit["demo"]["y"], atol=1e-12)
    csv = client.post("/api/export", json=full["demo"]).text.strip().splitlines()
    assert len(csv) == 1001


def test_models_and_fits_are_cached_by_content(tmp_path):
    app = studio.create_app(tmp_path)
    client, cache = TestClient(app), app.state.cache
    t, y = mouse_samples()
    fit = client.post("/api/fit", json={"t": t, "y": y}).json()
    misses = cache.misses
    text = client.post("/api/model", json={"t": t, "y": y}).text  # the same fit: no refit
    assert cache.misses == misses and cache.hits >= 1
    assert json.loads(text)["weights"] == fit["model"]["weights"]
    model = fit["model"]
    a = client.post("/api/rollout", json={"model": model, "goal": [0.1, 0.2]}).json()
    misses = cache.misses
    b = client.post("/api/rollout", json={"model": model, "goal": [0.3, 0.2]}).json()
    assert cache.misses == misses  # a drag reuses the parsed model
    assert np.allclose(a["y"][-1], [0.1, 0.2], atol=0.02) and np.allclose(
        b["y"][-1], [0.3, 0.2], atol=0.02
    )
    other = json.loads(json.dumps(model))
    other["weights"][0][0] += 50.0
    c = client.post("/api/rollout", json={"model": other, "goal": [0.3, 0.2]}).json()
    assert cache.misses == misses + 1 and not np.allclose(c["y"], b["y"])  # another model


def test_model_cache_is_bounded():
    cache = compute.ModelCache(size=3)
    for k in range(10):
        assert cache.get(k, lambda k=k: k * k) == k * k
    assert len(cache) == 3 and cache.get(9, lambda: None) == 81


def test_server_connections_have_tcp_nodelay():
    """Without it each keep-alive request waited for the client's delayed ACK (~40 ms)."""
    sock = studio.listening_socket()
    try:
        sock.bind(("127.0.0.1", 0))
        sock.listen(1)
        client = socket.create_connection(sock.getsockname())
        conn, _ = sock.accept()
        assert conn.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY)
        assert conn.proto == socket.IPPROTO_TCP  # what asyncio checks before setting it
        conn.close()
        client.close()
    finally:
        sock.close()
