// dmpkit studio page: pointer recording, live fit/rollout through the JSON API, 2-link arm.
"use strict";
const $ = (id) => document.getElementById(id);
const svg = $("cv");
const L1 = 0.8, L2 = 0.7; // arm link lengths (base at the origin)
let recording = false, raw = [], t0 = 0, model = null, demo = null, path = null;
let start = null, goal = null, obstacles = [], drag = null, playing = null, pending = false;

function msg(text) { $("msg").textContent = text || ""; }
function toWorld(ev) {
  const p = svg.createSVGPoint(); p.x = ev.clientX; p.y = ev.clientY;
  const q = p.matrixTransform(svg.getScreenCTM().inverse());
  return [q.x, -q.y];
}
function d(points) { return points.length ? "M" + points.map((p) => p[0].toFixed(4) + "," + p[1].toFixed(4)).join("L") : ""; }
async function api(url, body, raw) {
  const r = await fetch(url, body === undefined ? {} : { method: "POST", headers: { "content-type": "application/json" }, body: JSON.stringify(body) });
  const text = await r.text();
  if (!r.ok) {
    let m = text; try { m = JSON.parse(text).detail; } catch (e) {}
    const err = new Error(r.status + ": " + m); err.status = r.status; throw err;
  }
  return !raw && r.headers.get("content-type").includes("json") ? JSON.parse(text) : text;
}
function setPt(el, p) { el.setAttribute("cx", p[0]); el.setAttribute("cy", p[1]); }
function draw() {
  $("raw").setAttribute("d", d(raw.map((s) => s.slice(1))));
  $("demo").setAttribute("d", demo ? d(demo.y) : "");
  $("fit").setAttribute("d", path ? d(path.y) : "");
  [["start", start], ["goal", goal]].forEach(([id, p]) => { // hidden until there is a movement
    $(id).style.display = p ? "" : "none"; if (p) setPt($(id), p); });
  const g = $("obstacles"); g.innerHTML = "";
  obstacles.forEach((o, i) => {
    const c = document.createElementNS("http://www.w3.org/2000/svg", "circle");
    c.setAttribute("class", "obs"); c.setAttribute("r", o.radius); setPt(c, o.center); c.dataset.i = i;
    g.appendChild(c);
  });
}
const r4 = (v) => Math.round(v * 1e4) / 1e4, r5 = (v) => Math.round(v * 1e5) / 1e5;
function params() { // raw samples rounded to 0.1 ms and 1e-5 (1/500 px): a smaller body to parse
  const p = { n_basis: +$("nb").value, formulation: $("form").value, method: $("meth").value,
              t: raw.map((s) => r4(s[0])), y: raw.map((s) => [r5(s[1]), r5(s[2])]) };
  if ($("sm").value !== "") p.smoothing = +$("sm").value;
  return p;
}
async function learn() {
  if (raw.length < 3) { msg("draw a movement first (R, then drag)"); return; }
  try {
    const r = await api("/api/fit", params());
    model = r.model; demo = r.demo; path = r.rollout;
    start = demo.y[0].slice(); goal = demo.y[demo.y.length - 1].slice();
    $("dur").value = model.defaults.duration.toFixed(3);
    $("err").textContent = "error: " + r.error.toExponential(2) + " (smoothing " + r.smoothing.toFixed(3) + " s)";
    msg(""); draw();
  } catch (e) { msg(e.message); }
}
function rolloutBody(extra) {
  return Object.assign({ model, start, goal, duration: +$("dur").value,
    obstacles: obstacles.map((o) => ({ kind: o.kind, center: o.center, radius: o.radius })) }, extra || {});
}
let again = false; // an edit arrived while a request was in flight: run once more after it
async function rollout() {
  if (!model) return;
  if (pending) { again = true; return; }
  pending = true;
  try { path = await api("/api/rollout", rolloutBody()); msg(""); draw(); }
  catch (e) { path = null; draw(); msg(e.message); } // no stale path beside the refusal
  finally { pending = false; if (again) { again = false; rollout(); } }
}
function ik(p) { // analytic 2-link inverse kinematics (elbow down), clamped to the workspace
  const r2 = p[0] * p[0] + p[1] * p[1];
  let c2 = (r2 - L1 * L1 - L2 * L2) / (2 * L1 * L2); c2 = Math.max(-1, Math.min(1, c2));
  const q2 = Math.acos(c2);
  const q1 = Math.atan2(p[1], p[0]) - Math.atan2(L2 * Math.sin(q2), L1 + L2 * Math.cos(q2));
  return [q1, q2];
}
function showArm(p) {
  const [q1, q2] = ik(p);
  const e = [L1 * Math.cos(q1), L1 * Math.sin(q1)];
  const h = [e[0] + L2 * Math.cos(q1 + q2), e[1] + L2 * Math.sin(q1 + q2)];
  $("arm").setAttribute("points", "0,0 " + e.join(",") + " " + h.join(","));
  $("joints").textContent = "q1 = " + (q1 * 180 / Math.PI).toFixed(1) + " deg, q2 = " + (q2 * 180 / Math.PI).toFixed(1) + " deg";
}
function play() {
  if (!path) return;
  const began = performance.now(), traj = path, goal0 = goal.slice();
  playing = { began };
  function frame(now) {
    if (!playing) return;
    const t = (now - began) / 1000;
    let k = traj.t.findIndex((v) => v >= t); if (k < 0) k = traj.t.length - 1;
    showArm(traj.y[k]);
    if ($("gchg").checked && (goal[0] !== goal0[0] || goal[1] !== goal0[1]) && !playing.changed) {
      playing.changed = true; // goal dragged while playing: re-plan with a goal change at t
      api("/api/rollout", rolloutBody({ goal: goal0, goal_change: { time: t, goal } }))
        .then((r) => { path = r; draw(); playing = null; playFrom(r, t); }).catch((e) => msg(e.message));
      return;
    }
    if (k < traj.t.length - 1) requestAnimationFrame(frame); else playing = null;
  }
  requestAnimationFrame(frame);
}
function playFrom(traj, t1) {
  const began = performance.now() - t1 * 1000; playing = { began, changed: true };
  function frame(now) {
    const t = (now - began) / 1000;
    let k = traj.t.findIndex((v) => v >= t); if (k < 0) k = traj.t.length - 1;
    showArm(traj.y[k]);
    if (k < traj.t.length - 1 && playing) requestAnimationFrame(frame); else playing = null;
  }
  requestAnimationFrame(frame);
}
function download(name, text, type) {
  const a = document.createElement("a");
  a.href = URL.createObjectURL(new Blob([text], { type })); a.download = name; a.click();
}
svg.addEventListener("pointerdown", (ev) => {
  const p = toWorld(ev);
  if (recording) { raw = [[0, p[0], p[1]]]; t0 = ev.timeStamp; drag = { rec: true }; } // R: draw, even over a handle
  else if (ev.target.classList.contains("obs")) drag = { obs: +ev.target.dataset.i };
  else if (ev.target.id === "start" || ev.target.id === "goal") drag = { pt: ev.target.id };
  if (drag) svg.setPointerCapture(ev.pointerId);
});
svg.addEventListener("pointermove", (ev) => {
  if (!drag) return;
  const p = toWorld(ev);
  if (drag.rec) { raw.push([(ev.timeStamp - t0) / 1000, p[0], p[1]]); draw(); return; }
  if (drag.obs !== undefined) obstacles[drag.obs].center = p;
  else if (drag.pt === "start") start = p; else goal = p;
  draw(); if (!playing) rollout();
});
svg.addEventListener("pointerup", () => { if (drag && drag.rec) recording = false; drag = null; if (model) rollout(); });
svg.addEventListener("wheel", (ev) => {
  if (!ev.target.classList.contains("obs")) return;
  ev.preventDefault(); const o = obstacles[+ev.target.dataset.i];
  o.radius = Math.max(0.02, o.radius * (ev.deltaY < 0 ? 1.1 : 0.9)); draw(); rollout();
});
function clear() { raw = []; model = demo = path = start = goal = null; recording = false; obstacles = []; draw(); msg(""); }
function record() { recording = true; msg("recording: drag in the figure"); }
document.addEventListener("keydown", (ev) => {
  if (ev.target.tagName === "INPUT") return;
  const k = ev.key.toLowerCase();
  if (k === "r") record(); else if (k === "s") learn(); else if (k === "d") clear();
});
$("bR").onclick = record; $("bS").onclick = learn; $("bD").onclick = clear; $("bPlay").onclick = play;
["nb", "form", "meth", "sm"].forEach((id) => $(id).addEventListener("change", () => { if (model) learn(); }));
$("dur").addEventListener("change", rollout);
$("bObs").onclick = () => {
  if (!path) { msg("learn a movement first"); return; }
  const half = +$("dur").value / 2; // on the path half way through the movement
  let k = path.t.findIndex((v) => v >= half); if (k < 0) k = Math.floor(path.t.length / 2);
  const m = path.y[k];
  obstacles.push({ kind: $("okind").value, center: [m[0], m[1]], radius: 0.1 }); draw(); rollout();
};
$("bModel").onclick = async () => {
  if (!model) { msg("learn or open a movement first"); return; }
  try { // an opened model has no recording to refit: its own JSON is the file
    const text = raw.length < 3 ? JSON.stringify(model, null, 1) + "\n" : await api("/api/model", params(), true);
    download($("name").value + ".json", text, "application/json");
  } catch (e) { msg(e.message); }
};
$("bCsv").onclick = async () => { // the smoothed demonstration at full resolution
  if (!demo) return;
  try { const r = await api("/api/fit", Object.assign(params(), { points: 5000 }));
        download($("name").value + ".csv", await api("/api/export", r.demo), "text/csv"); } catch (e) { msg(e.message); }
};
function svgText() { return new XMLSerializer().serializeToString(svg); }
$("bSvg").onclick = () => download($("name").value + ".svg", svgText(), "image/svg+xml");
function png(scale) { // the SVG drawn on a canvas by the browser itself: no network, no library
  return new Promise((resolve, reject) => {
    const img = new Image(), w = svg.width.baseVal.value, h = svg.height.baseVal.value;
    img.onload = () => {
      const c = document.createElement("canvas"); c.width = w * scale; c.height = h * scale;
      const g = c.getContext("2d"); g.fillStyle = "#fff"; g.fillRect(0, 0, c.width, c.height);
      g.drawImage(img, 0, 0, c.width, c.height); c.toBlob(resolve, "image/png");
    };
    img.onerror = () => reject(new Error("the figure could not be rendered"));
    img.src = "data:image/svg+xml;charset=utf-8," + encodeURIComponent(svgText());
  });
}
$("bPng").onclick = async () => {
  try { const a = document.createElement("a"); a.href = URL.createObjectURL(await png(1));
        a.download = $("name").value + ".png"; a.click(); } catch (e) { msg(e.message); }
};
let library = false; // --library FILE: save into and open from the motion library
async function entries() {
  try {
    const sel = $("entries"); sel.innerHTML = "";
    const items = library ? (await api("/api/library/list")).entries.map((e) => ({ label: e.name + "@" + e.version + (e.tags.length ? " [" + e.tags.join(", ") + "]" : ""), name: e.name, version: e.version }))
                          : (await api("/api/list")).models.map((n) => ({ label: n, name: n }));
    items.forEach((e) => { const o = document.createElement("option"); o.textContent = e.label; o.value = JSON.stringify(e); sel.appendChild(o); });
  } catch (e) { msg(e.message); }
}
$("entries").addEventListener("change", () => { const e = JSON.parse($("entries").value); $("name").value = e.name; });
async function saveFile(name) { // never replaces a file without asking (the server: 409)
  try { const r = await api("/api/save", { name, model }); msg("saved " + r.saved); return true; }
  catch (e) { if (e.status !== 409) throw e; }
  if (!confirm(name + ".json exists in the studio folder. Replace it?")) { msg("not saved: " + name + ".json kept"); return false; }
  const r = await api("/api/save", { name, model, overwrite: true }); msg("replaced " + r.saved); return true;
}
$("bSave").onclick = async () => {
  if (!model) { msg("learn a movement first"); return; }
  try {
    if (library) { const e = await api("/api/library/save", { name: $("name").value, tags: $("tags").value, model }); msg("saved " + e.name + "@" + e.version + " in the library"); }
    else if (!(await saveFile($("name").value))) return;
    await entries();
  } catch (e) { msg(e.message); }
};
$("bOpen").onclick = async () => {
  try {
    let url = "/api/open?name=" + encodeURIComponent($("name").value);
    if (library) {
      const sel = $("entries").value ? JSON.parse($("entries").value) : null;
      url = "/api/library/open?name=" + encodeURIComponent($("name").value);
      if (sel && sel.name === $("name").value) url += "&version=" + sel.version;
    }
    model = await api(url);
    start = model.defaults.start; goal = model.defaults.goal; demo = null; raw = []; obstacles = [];
    $("dur").value = model.defaults.duration; await rollout();
  } catch (e) { msg(e.message); }
};
api("/api/config").then((c) => { library = c.library; document.body.classList.toggle("library", library);
  $("where").textContent = library ? "motion library" : "folder"; entries(); }).catch((e) => msg(e.message));
draw();
