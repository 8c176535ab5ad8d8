"""Studio round trip: fit + rollout + JSON for a 1000-sample mouse demonstration (< 30 ms).

Two measurements:

* **What a user feels**: a real uvicorn server (``dmpkit.studio.app.serve``) in a subprocess on
  127.0.0.1, a keep-alive ``httpx`` client, wall time per request (median and 90th percentile).
  A drag is a sequence of requests with a new goal (or obstacle centre) each, as the page sends
  them. Page load: ``GET /`` and ``GET /studio.js`` on a fresh connection.
* **Server-side compute**: the same requests to the app called directly as an ASGI
  application in this process (no HTTP, no TestClient), CPU time (``process_time``).

Page load also in Debian's Chromium through Playwright when both are installed.

Run alone: ``python bench/studio.py`` (about a minute).
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SRC = Path(__file__).resolve().parent.parent / "src"
sys.path.insert(0, str(SRC))

REPEATS = 25


def _samples(n=1000, seed=0):
    """A mouse stroke as the page sends it: times rounded to 0.1 ms, positions to 1e-5."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.004, 0.02, n))
    th = (t - t[0]) / (t[-1] - t[0])
    y = np.c_[np.cos(np.pi * th) * 0.8, np.sin(np.pi * th) * 0.5] + rng.normal(0, 0.003, (n, 2))
    return np.round(t, 4).tolist(), np.round(y, 5).tolist()


def _bodies(model, kind):
    """REPEATS request bodies of a drag: the goal (and obstacle) move a little each time."""
    out = []
    for k in range(REPEATS + 1):
        goal = [-0.6 + 0.004 * k, 0.1 - 0.002 * k]
        body = {"model": model, "goal": goal}
        if kind:
            body["obstacles"] = [{"kind": kind, "center": [0.0 + 0.002 * k, 0.45], "radius": 0.05}]
        out.append(body)
    return out


def _cases(post):
    """(label, list of (url, body)) for every row; ``post`` fits a body and returns its JSON."""
    t, y = _samples()
    cases = []
    for samples, n_basis in ((1000, 30), (1000, 100), (200, 30)):
        fit = {"t": t, "y": y, "n_basis": n_basis, "samples": samples}
        model = post("/api/fit", fit)["model"]
        tag = f"{samples} resampled, n_basis {n_basis}"
        # a refit: n_basis changed in the page (the fit cache must not answer it)
        fits = [dict(fit, smoothing=0.01 + 1e-4 * k) for k in range(REPEATS + 1)]
        cases.append((f"fit ({tag})", [("/api/fit", b) for b in fits]))
        for kind, label in ((None, "goal drag"), ("steering", "+ steering obstacle"),
                            ("potential", "+ potential field")):  # fmt: skip
            bodies = _bodies(model, kind)
            cases.append((f"{label} ({tag})", [("/api/rollout", b) for b in bodies]))
    return cases


def _stats(ms):
    ms = np.asarray(ms[1:])  # the first request of each row warms up
    return float(np.median(ms)), float(np.percentile(ms, 90))


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _real_server(folder, src=None):
    src = SRC if src is None else src
    port = _free_port()
    env = dict(os.environ, PYTHONPATH=str(src))
    code = f"from dmpkit.studio.app import serve; serve({str(folder)!r}, port={port})"
    proc = subprocess.Popen(
        [sys.executable, "-c", code], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    url = f"http://127.0.0.1:{port}"
    import httpx

    for _ in range(200):
        try:
            httpx.get(url + "/api/list", timeout=1.0)
            return proc, url
        except httpx.TransportError:
            time.sleep(0.05)
    proc.kill()
    raise RuntimeError("the studio server did not start: " + proc.stderr.read().decode())


def measure_http(src=None):
    """Rows ``(label, median ms, p90 ms)`` through a real server and a keep-alive client."""
    import httpx

    folder = tempfile.mkdtemp(prefix="dmpkit-studio-bench-")
    proc, url = _real_server(folder, src)
    rows = []
    try:
        import http.client

        host, port = url.rsplit("//", 1)[1].split(":")
        loads = []
        for _ in range(REPEATS + 1):
            t0 = time.perf_counter()
            conn = http.client.HTTPConnection(host, int(port))  # a new connection, as a new tab
            for path in ("/", "/studio.js", "/api/config", "/api/list"):
                conn.request("GET", path)
                r = conn.getresponse()
                r.read()
                assert r.status in (200, 404)  # /api/config: 404 on older studios
            conn.close()
            loads.append(1e3 * (time.perf_counter() - t0))
        rows.append(("page load over HTTP (/, /studio.js, /api/config, /api/list)", *_stats(loads)))
        rows.extend(measure_browser(url))
        with httpx.Client(base_url=url, timeout=30.0) as client:

            def post(path, body):
                r = client.post(path, json=body)
                assert r.status_code == 200, r.text
                return r.json()

            empty = []
            for _ in range(REPEATS + 1):
                t0 = time.perf_counter()
                client.get("/api/list")
                empty.append(1e3 * (time.perf_counter() - t0))
            rows.append(("empty GET /api/list", *_stats(empty)))
            head = {"content-type": "application/json"}
            for label, requests in _cases(post):
                ms = []
                for path, body in requests:
                    # encoded beforehand, as the browser's JSON.stringify (well under 1 ms);
                    # Python's json.dumps of a 1000-sample body costs more than the round trip
                    content = json.dumps(body, separators=(",", ":")).encode()
                    t0 = time.perf_counter()
                    r = client.post(path, content=content, headers=head)
                    r.json()
                    ms.append(1e3 * (time.perf_counter() - t0))
                    assert r.status_code == 200, r.text
                rows.append((label, *_stats(ms)))
    finally:
        proc.terminate()
        proc.wait(10)
    return rows


def measure_browser(url, pages=REPEATS // 2):
    """Page load in Debian's Chromium (Playwright, navigation timing ``loadEventEnd``): the
    first page of a just-started browser, then fresh contexts (no cache). Empty when
    Playwright or /usr/bin/chromium is missing."""
    chromium = Path("/usr/bin/chromium")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        return []
    if not chromium.exists():
        return []
    loads = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(chromium), args=["--no-sandbox"])
        for _ in range(pages + 1):
            context = browser.new_context()
            page = context.new_page()
            page.goto(url + "/")
            page.wait_for_load_state("load")
            loads.append(
                page.evaluate("performance.getEntriesByType('navigation')[0].loadEventEnd")
            )
            context.close()
        browser.close()
    return [
        ("page load in Chromium, first page of a new browser", loads[0], loads[0]),
        ("page load in Chromium, new context (no cache)", *_stats(loads)),
    ]


def measure_inprocess():
    """Rows ``(label, median CPU ms)``: the app called directly as an ASGI application in
    this process (routing, body, validation, compute, JSON reply; no HTTP, no TestClient)."""
    import asyncio

    from dmpkit.studio.app import create_app

    app = create_app(tempfile.mkdtemp(prefix="dmpkit-studio-bench-"))
    loop = asyncio.new_event_loop()

    def call(method, path, body=b""):
        scope = {
            "type": "http",
            "asgi": {"version": "3.0"},
            "http_version": "1.1",
            "method": method,
            "scheme": "http",
            "path": path,
            "raw_path": path.encode(),
            "query_string": b"",
            "root_path": "",
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(body)).encode()),
            ],
            "client": ("127.0.0.1", 1),
            "server": ("127.0.0.1", 80),
        }
        inbox = [{"type": "http.request", "body": body, "more_body": False}]
        out = []

        async def receive():
            return inbox.pop() if inbox else {"type": "http.disconnect"}

        async def send(message):
            out.append(message)

        loop.run_until_complete(app(scope, receive, send))
        assert out[0]["status"] == 200, out
        return b"".join(m.get("body", b"") for m in out[1:])

    def post(path, body):
        return json.loads(call("POST", path, json.dumps(body).encode()))

    def cpu(fn):
        t0 = time.process_time()
        fn()
        return 1e3 * (time.process_time() - t0)

    rows = [("empty GET /api/list", _stats([cpu(lambda: call("GET", "/api/list"))
                                            for _ in range(REPEATS + 1)])[0])]  # fmt: skip
    for label, requests in _cases(post):
        contents = [(p, json.dumps(b, separators=(",", ":")).encode()) for p, b in requests]
        ms = [cpu(lambda p=p, c=c: json.loads(call("POST", p, c))) for p, c in contents]
        rows.append((label, _stats(ms)[0]))
    loop.close()
    return rows


def fidelity():
    """Deviation of the studio's coupled path (page grid, dt = duration/100) from a runner
    stepping at 1 kHz, over obstacle placements: rows ``(kind, integrator, median, p90,
    max)`` in % of the extent."""
    from dmpkit.studio import app

    try:
        from dmpkit.studio import compute
    except ImportError:  # an older studio (python bench/studio.py --src OLD/src)
        return []
    t, y = _samples(300)
    dmp = app._fit({"t": t, "y": y, "n_basis": 30})[0]
    free, tau = dmp.rollout(), dmp.duration
    rows = []
    for kind in ("steering", "potential"):
        devs = {name: [] for name in compute.INTEGRATORS}
        for frac in (0.2, 0.5, 0.8):
            for radius in (0.0, 0.1, 0.2):
                for offset in (0.0, -0.05):
                    c = free.y[int(frac * (len(free.y) - 1))] + np.array([0.0, offset])
                    body = {"obstacles": [{"kind": kind, "center": c.tolist(), "radius": radius}]}
                    obs = app._obstacles(body, 2, dmp.extent)
                    args = (dmp, dmp.start, dmp.goal, tau)
                    ft, fy = compute.coupled_rollout(*args, 1e-3, 2 * tau, obs, "runner")
                    for name in compute.INTEGRATORS:
                        ct, cy = compute.coupled_rollout(*args, tau / 100, 2 * tau, obs, name)
                        ref = np.stack([np.interp(ct, ft, fy[:, d]) for d in range(2)], 1)
                        devs[name].append(100 * np.max(np.abs(cy - ref)) / dmp.extent)
        for name, v in devs.items():
            rows.append((kind, name, np.median(v), np.percentile(v, 90), np.max(v)))
    return rows


def run() -> list[str]:
    http = measure_http()
    local = dict(measure_inprocess())
    lines = [
        "## Studio round trip",
        "",
        "A 1000-sample irregular, noisy mouse stroke (the page's /api/fit body), then drags "
        f"({REPEATS} requests, each with a new goal and obstacle centre). **Wall**: a real "
        "uvicorn studio in a subprocess on 127.0.0.1, a keep-alive httpx client, wall time "
        "per request (the body encoded beforehand, as the page's JSON.stringify; the reply "
        "decoded with json.loads inside the timing), median and 90th percentile "
        "in ms (what the page feels; target < 30 ms per edit). **Server CPU**: the same "
        "requests to the app called directly as an ASGI application in this process "
        "(routing, validation, compute, JSON reply; no HTTP), median CPU time in ms. A rollout is sent at the page's "
        "resolution (dt = duration/100 to twice the duration: 201 samples); a fit returns the "
        "fitted curve and the demonstration at <= 200 samples (the full demonstration on "
        "request). Page load: a new connection fetching what the page fetches; in Chromium "
        "the navigation timing's loadEventEnd.",
        "",
        "| request | wall median [ms] | wall p90 [ms] | server CPU [ms] |",
        "|---|---|---|---|",
    ]
    for label, med, p90 in http:
        cpu = local.get(label)
        lines.append(f"| {label} | {med:.1f} | {p90:.1f} | {'' if cpu is None else f'{cpu:.1f}'} |")
    lines += [
        "",
        "Coupled path at the page's grid (dt = duration/100, to twice the duration) against a "
        "runner stepping at 1 kHz: largest distance over the movement in % of the extent, over "
        "18 obstacle placements per kind (at 20/50/80 % of the path, on it and 0.05 beside it, "
        "radius 0/0.1/0.2). 'runner': the coupling held over each step (what Runner and "
        "DMP.rollout(couplings=) do on that grid); 'heun': the studio's default "
        "(predictor-corrector, two coupling evaluations per step).",
        "",
        "| obstacle | integrator | median [%] | p90 [%] | max [%] |",
        "|---|---|---|---|---|",
    ]
    for kind, name, med, p90, top in fidelity():
        lines.append(f"| {kind} | {name} | {med:.2f} | {p90:.2f} | {top:.2f} |")
    return lines


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--src":  # measure another checkout's sources
        SRC = Path(sys.argv[2]).resolve()
        sys.path.insert(0, str(SRC))
    print("\n".join(run()))
