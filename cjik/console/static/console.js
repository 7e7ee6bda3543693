// cjik console: the scene, hold to enable, jog keys, the status (cjik/console/server.py).
import * as THREE from "three";
import { OrbitControls } from "/static/vendor/three/controls/OrbitControls.js";
import { TransformControls } from "/static/vendor/three/controls/TransformControls.js";

const $ = (id) => document.getElementById(id);
const JOG = new Set(["KeyW", "KeyS", "KeyA", "KeyD", "KeyR", "KeyF", "KeyI", "KeyK", "KeyJ", "KeyL", "KeyU", "KeyO"]);
const held = new Set();            // jog keys held now
let spaceHeld = false, pointerHeld = false;
let ws = null, holder = false, free = false;
const history = [];                // [t, axis distance mm] over the last 10 s

// -- the live connection ------------------------------------------------------------------
function connect() {
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  const token = new URLSearchParams(location.search).get("token") || "";
  ws = new WebSocket(`${scheme}://${location.host}/ws?token=${encodeURIComponent(token)}`);
  ws.onopen = () => { $("link").textContent = "connected"; $("link").className = "ok"; };
  ws.onclose = () => {
    $("link").textContent = "connection lost — the arm halts"; $("link").className = "bad";
    holder = false; showControl(); setTimeout(connect, 1000);
  };
  ws.onmessage = (event) => {
    const m = JSON.parse(event.data);
    if (m.type === "scene") buildScene(m);
    else if (m.type === "frame") onFrame(m);
    else if (m.type === "control") { holder = m.holder; free = m.free; showControl(); }
    else if (m.type === "error") console.warn("console:", m.message);
  };
}

function send(obj) { if (ws && ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify(obj)); }

function inputState() {
  const visible = document.visibilityState === "visible";
  return {
    type: "input",
    keys: visible ? [...held] : [],
    deadman: visible && (spaceHeld || pointerHeld),
    linear: Number($("linear").value) / 100,
    angular: Number($("angular").value),
    frame: $("frame").value,
  };
}
function sendInput() { if (holder) send(inputState()); }
setInterval(() => { if (document.visibilityState === "visible") sendInput(); }, 50);  // heartbeat

// -- keys: held, never latched --------------------------------------------------------------
window.addEventListener("keydown", (e) => {
  if (e.target.tagName === "INPUT" || e.target.tagName === "SELECT") return;
  if (e.code === "Space") { e.preventDefault(); if (!spaceHeld) { spaceHeld = true; showEnable(); sendInput(); } return; }
  if (JOG.has(e.code)) { e.preventDefault(); if (!held.has(e.code)) { held.add(e.code); sendInput(); } }
});
window.addEventListener("keyup", (e) => {
  // (Space is the deadman only: it must not also press a focused button)
  if (e.code === "Space") { e.preventDefault(); spaceHeld = false; showEnable(); sendInput(); return; }
  if (held.delete(e.code)) sendInput();
});
function releaseAll() { held.clear(); spaceHeld = false; pointerHeld = false; showEnable(); sendInput(); }
window.addEventListener("blur", releaseAll);
document.addEventListener("visibilitychange", () => { if (document.visibilityState !== "visible") { releaseAll(); send({ ...inputState(), keys: [], deadman: false }); } });

const enable = $("enable");
enable.addEventListener("pointerdown", (e) => { pointerHeld = true; enable.setPointerCapture(e.pointerId); showEnable(); sendInput(); });
for (const name of ["pointerup", "pointercancel", "lostpointercapture"])
  enable.addEventListener(name, () => { pointerHeld = false; showEnable(); sendInput(); });
function showEnable() { enable.classList.toggle("held", spaceHeld || pointerHeld); }

// a clicked button gives the focus back: no key may act on it afterwards
document.addEventListener("click", (e) => { if (e.target.tagName === "BUTTON") e.target.blur(); });
$("estop").onclick = () => send({ type: "estop" });
$("reset").onclick = () => send({ type: "reset" });
$("take").onclick = () => send({ type: "take" });
$("handover").onclick = () => { releaseAll(); send({ type: "handover" }); };
for (const id of ["linear", "angular", "frame"]) $(id).addEventListener("input", () => { showSpeeds(); sendInput(); });
function showSpeeds() {
  $("linear-v").textContent = `${Number($("linear").value).toFixed(1)} cm/s`;
  $("angular-v").textContent = `${Number($("angular").value).toFixed(2)} rad/s`;
}
function showControl() {
  $("control").textContent = holder ? "you hold control" : free ? "control is free" : "view only (another page holds control)";
  $("take").hidden = holder || !free;
  $("handover").hidden = !holder;
  for (const id of ["enable", "reset", "linear", "angular", "frame"]) $(id).disabled = !holder;
}

// -- the 3-D view -------------------------------------------------------------------------
const view = $("view");
let renderer = null;
try {
  renderer = new THREE.WebGLRenderer({ antialias: true });
  view.prepend(renderer.domElement);
} catch (err) { $("nogl").hidden = false; }
const scene = new THREE.Scene();
scene.background = new THREE.Color(0x20252b);
const camera = new THREE.PerspectiveCamera(45, 1, 0.01, 50);
camera.up.set(0, 0, 1);
scene.add(new THREE.HemisphereLight(0xffffff, 0x303030, 2.0));
const sun = new THREE.DirectionalLight(0xffffff, 1.5); sun.position.set(2, -3, 4); scene.add(sun);
const controls = renderer ? new OrbitControls(camera, renderer.domElement) : null;
const bodies = [];
let follow = "opening", framed = false;

const ball = (r, color) => new THREE.Mesh(new THREE.SphereGeometry(r, 20, 14), new THREE.MeshBasicMaterial({ color, depthTest: false, transparent: true, opacity: 0.9 }));
const opening = ball(0.006, 0xff3b30), fr = ball(0.004, 0xff9f0a);
opening.renderOrder = fr.renderOrder = 2;
const axisLine = new THREE.Line(new THREE.BufferGeometry().setFromPoints([new THREE.Vector3(), new THREE.Vector3()]),
  new THREE.LineBasicMaterial({ color: 0xffd60a, depthTest: false }));
axisLine.renderOrder = 2;
const target = new THREE.Group();
const targetBall = ball(0.01, 0x30d158); target.add(targetBall); target.add(new THREE.AxesHelper(0.05));
scene.add(opening, fr, axisLine, target);
let gizmo = null, dragging = false;
if (renderer) {
  gizmo = new TransformControls(camera, renderer.domElement);
  gizmo.attach(target); gizmo.setSize(0.7);
  scene.add(gizmo.getHelper());
  gizmo.addEventListener("dragging-changed", (e) => { dragging = e.value; controls.enabled = !e.value; });
  gizmo.addEventListener("objectChange", () => {
    if (!dragging || !holder) return;
    const q = target.quaternion;
    send({ type: "target", position: target.position.toArray(), quaternion: [q.w, q.x, q.y, q.z] });
  });
}
$("gizmo-mode").onclick = () => {
  if (!gizmo) return;
  const rotate = gizmo.getMode() === "translate";
  gizmo.setMode(rotate ? "rotate" : "translate");
  $("gizmo-mode").textContent = rotate ? "Target: turn" : "Target: move";
};
$("cam-opening").onclick = () => { follow = "opening"; framed = false; dirty = true; $("cam-opening").className = "on"; $("cam-robot").className = ""; };
$("cam-robot").onclick = () => { follow = "robot"; framed = false; dirty = true; $("cam-robot").className = "on"; $("cam-opening").className = ""; };

function geometryOf(g) {
  const [a, b, c] = g.size;
  let geo;
  if (g.type === "box") geo = new THREE.BoxGeometry(2 * a, 2 * b, 2 * c);
  else if (g.type === "sphere") geo = new THREE.SphereGeometry(a, 24, 16);
  else if (g.type === "ellipsoid") { geo = new THREE.SphereGeometry(1, 24, 16); geo.scale(a, b, c); }
  else if (g.type === "capsule") { geo = new THREE.CapsuleGeometry(a, 2 * b, 6, 16); geo.rotateX(Math.PI / 2); }
  else if (g.type === "cylinder") { geo = new THREE.CylinderGeometry(a, a, 2 * b, 24); geo.rotateX(Math.PI / 2); }
  else if (g.type === "plane") geo = new THREE.PlaneGeometry(2 * (a || 5), 2 * (b || 5));
  return geo;
}

function buildScene(m) {
  $("task").textContent = m.task || ""; $("backend").textContent = `(${m.backend})`;
  for (const b of bodies) scene.remove(b);
  bodies.length = 0;
  for (let i = 0; i < m.bodies.length; i++) { const grp = new THREE.Group(); bodies.push(grp); scene.add(grp); }
  for (const g of m.geoms) {
    const geo = geometryOf(g);
    if (!geo) continue;
    const [r, gr, bl, al] = g.rgba;
    const mat = new THREE.MeshStandardMaterial({ color: new THREE.Color(r, gr, bl), transparent: al < 1, opacity: al, roughness: 0.7 });
    const mesh = new THREE.Mesh(geo, mat);
    mesh.position.fromArray(g.pos);
    mesh.quaternion.set(g.quat[1], g.quat[2], g.quat[3], g.quat[0]);
    bodies[g.body].add(mesh);
  }
  framed = false;
}

let last = null;
function onFrame(m) {
  last = m;
  m.poses.forEach((p, i) => {
    const b = bodies[i]; if (!b) return;
    b.position.set(p[0], p[1], p[2]); b.quaternion.set(p[4], p[5], p[6], p[3]);
  });
  const k = m.markers || {};
  if (k.opening) opening.position.fromArray(k.opening);
  if (k.fr) fr.position.fromArray(k.fr);
  if (k.axis) axisLine.geometry.setFromPoints(k.axis.map((v) => new THREE.Vector3(...v)));
  if (k.target && !dragging) {
    target.position.fromArray(k.target.position);
    const q = k.target.quaternion; target.quaternion.set(q[1], q[2], q[3], q[0]);
  }
  showStatus(m.status || {});
  dirty = true;
}

function fmt(x, digits, unit) { return x === null || x === undefined ? "—" : `${x.toFixed(digits)}${unit}`; }
function showStatus(s) {
  const state = (s.state || "idle");
  $("state").textContent = state.toUpperCase(); $("state").className = `state ${state}`;
  $("deadman").textContent = s.deadman ? "DEADMAN HELD" : "DEADMAN RELEASED";
  $("deadman").className = s.deadman ? "held" : "released";
  $("estop-banner").hidden = !s.estop;
  const contact = contactLine(s);
  $("contact-banner").hidden = !contact; $("contact-banner").textContent = contact;
  $("solver").textContent = s.solver_status || "—";
  $("reason").textContent = s.estop ? "emergency stop latched" : (s.message || (state === "following" ? "following the operator" : ""));
  $("axis").textContent = fmt(s.axis_distance_mm, 4, " mm");
  $("depth").textContent = s.depth_mm === undefined || s.depth_mm === null ? "—" : `${s.depth_mm.toFixed(1)} of ${s.segment_mm.toFixed(0)} mm`;
  $("sigma").textContent = fmt(s.sigma_min, 4, "");
  $("limit").textContent = s.limit_use === null || s.limit_use === undefined ? "—" : `${(100 * s.limit_use).toFixed(0)} % (${s.limit_joint})`;
  $("scale").textContent = fmt(s.scale, 2, "");
  $("rtf").textContent = fmt(s.real_time_factor, 2, "×");
  $("behind").hidden = !s.behind;
  if (s.behind) $("behind").textContent = `the simulation falls behind real time (${s.real_time_factor.toFixed(2)}×)`;
  if (s.t !== undefined && s.axis_distance_mm !== null && s.axis_distance_mm !== undefined) {
    if (history.length && s.t < history[history.length - 1][0]) history.length = 0;
    history.push([s.t, s.axis_distance_mm]);
    while (history.length && history[0][0] < s.t - 10) history.shift();
    drawPlot();
  }
}

// the contact the joint torques felt (status.contact, cjik/console/backends.py), one line:
// "contact 2.31 N at 180° in the plate (released), holding — press Reset to resume"
const REACTION = { backing_off: "backing off the rim", holding: "holding", reregistering: "re-registering the opening", probing: "probing for the rim" };
function contactLine(s) {
  const c = s.contact;
  if (!c) return "";
  const force = c.force_n === null ? "force unknown" : `${c.force_n.toFixed(2)} N`;
  const angle = c.direction_deg === null ? "" : ` at ${c.direction_deg.toFixed(0)}° in the plate`;
  let line = `contact ${force}${angle} (${c.detected ? "still felt" : "released"})`;
  if (c.reaction && c.reaction !== "following") line += `, ${REACTION[c.reaction] || c.reaction}`;
  if (s.state === "contact") line += c.reaction === "holding" ? " — press Reset to resume" : " — Reset resumes";
  return line;
}

function drawPlot() {
  const c = $("plot"), g = c.getContext("2d"), w = c.width, h = c.height;
  g.clearRect(0, 0, w, h);
  if (!history.length) return;
  const t1 = history[history.length - 1][0], top = Math.max(0.01, ...history.map((p) => p[1])) * 1.2;
  g.strokeStyle = "#444"; g.beginPath(); g.moveTo(0, h - 1); g.lineTo(w, h - 1); g.stroke();
  g.strokeStyle = "#ff3b30"; g.beginPath();
  history.forEach(([t, d], i) => { const x = w * (1 - (t1 - t) / 10), y = h - 2 - (h - 14) * d / top; i ? g.lineTo(x, y) : g.moveTo(x, y); });
  g.stroke();
  g.fillStyle = "#aaa"; g.font = "11px sans-serif";
  g.fillText(`${top.toFixed(4)} mm`, 4, 11); g.fillText("last 10 s", w - 52, 11);
}

function resize() {
  if (!renderer) return;
  const w = view.clientWidth, h = view.clientHeight;
  renderer.setSize(w, h, false); camera.aspect = w / h; camera.updateProjectionMatrix();
}
window.addEventListener("resize", () => { resize(); dirty = true; });

function frameCamera() {
  if (!last || !last.markers || !last.markers.opening) return;
  const o = new THREE.Vector3(...last.markers.opening);
  if (follow === "opening") {
    if (!framed) { camera.position.set(o.x + 0.2, o.y - 0.3, o.z + 0.22); framed = true; }
    const delta = o.clone().sub(controls.target);
    controls.target.add(delta); camera.position.add(delta);  // follow the opening
  } else if (!framed) {
    controls.target.set(o.x * 0.5, o.y * 0.5, Math.max(0.3, o.z * 0.6));
    camera.position.set(o.x + 1.6, o.y - 2.0, o.z + 1.2); framed = true;
  }
}

// drawn when something changed (a frame, the camera, the gizmo), not 60 times a second: a
// software-rendered page stays responsive, and its deadman messages keep coming
let dirty = true;
const redraw = () => { dirty = true; };
if (controls) controls.addEventListener("change", redraw);
if (gizmo) gizmo.addEventListener("change", redraw);
// and at most a third of the time: a slow (software) renderer must leave the page free to
// send the deadman (a page silent for 0.25 s counts as released)
let lastRender = 0, renderCost = 0;
function animate(now) {
  requestAnimationFrame(animate);
  if (!renderer || !dirty || now - lastRender < Math.max(50, 3 * renderCost)) return;
  dirty = false;
  const start = performance.now();
  frameCamera(); controls.update(); renderer.render(scene, camera);
  renderer.getContext().finish();  // (the cost of the frame, not of its queueing)
  renderCost = performance.now() - start;
  lastRender = now;
}
resize(); showSpeeds(); showControl(); connect(); requestAnimationFrame(animate);
