// The studio page: the arena from above at true scale (SVG, world metres, y up), edited
// by dragging; the server plans, checks, saves and drives the agent (see server.py).
//
// The state is absolute (every box, the start, the goal): undo and redo keep whole
// states, and the server turns any state into the file's bytes plus the edits it needs.

import { call } from "./api.js";

const NS = "http://www.w3.org/2000/svg";
const $ = (id) => document.getElementById(id);
const svg = $("arena");
const clone = (o) => JSON.parse(JSON.stringify(o));
const same = (a, b) => JSON.stringify(a) === JSON.stringify(b);
const rad = (d) => (d * Math.PI) / 180;
const deg = (r) => (r * 180) / Math.PI;
const AGENT_DEBOUNCE_MS = 150;
// This page's id: its saves carry it with their change number, so the server keeps the
// later of two quick saves on disk whichever order they arrive in.
const SESSION = (crypto.randomUUID ? crypto.randomUUID() : String(Math.random()).slice(2));
const MIN_HALF = 0.01;

let info = null; // bounds, radii, walls, locked (from the server)
let state = null; // the arena as shown
let savedJSON = null; // the state last opened or saved
let canSave = true;
let undoStack = [];
let redoStack = [];
let selected = null; // {kind: "box", name} | {kind: "start"} | {kind: "goal"}
let drag = null;
let version = 0;
const changedAt = new Map(); // version -> performance.now() when it was made
let evalResult = null;
let evalVersion = -1;
let evalBusy = false;
let evalAgain = false;
let agentOn = false;
let agentResult = null;
let agentVersion = -1;
let agentTimer = null;
let agentAsked = -1;

// Timings of the page (read by the browser tests' bench): change -> drawn, in ms.
const bench = { path: [], agent: [] };
window.studio = {
  bench,
  get state() { return clone(state); },
  get version() { return version; },
  get pathVersion() { return evalVersion; },
  get agentVersion() { return agentVersion; },
  get result() { return evalResult; },
  get agent() { return agentResult; },
  select(kind, name) { select(kind ? { kind, name } : null); },
  screen(x, y) { // a world point's position on the screen (CSS pixels)
    const p = new DOMPoint(x, y).matrixTransform(world.getScreenCTM());
    return { x: p.x, y: p.y };
  },
};

// ------------------------------------------------------------------ layers

function el(tag, attrs = {}, parent = null) {
  const e = document.createElementNS(NS, tag);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  if (parent) parent.appendChild(e);
  return e;
}

let world, gFloor, gGrid, gBoxes, gPaths, gItems, gHandles;

function setupSvg() {
  const [xmin, ymin, xmax, ymax] = info.bounds;
  const pad = Math.max(0.4, 0.04 * Math.max(xmax - xmin, ymax - ymin));
  svg.replaceChildren();
  gridKey = null;
  svg.setAttribute("viewBox", `${xmin - pad} ${ymin - pad} ${xmax - xmin + 2 * pad} ${ymax - ymin + 2 * pad}`);
  svg.setAttribute("preserveAspectRatio", "xMidYMid meet");
  // World coordinates, y up: (x, y) -> (x, ymin + ymax - y).
  world = el("g", { transform: `matrix(1 0 0 -1 0 ${ymin + ymax})` }, svg);
  gFloor = el("g", {}, world);
  gGrid = el("g", {}, world);
  gBoxes = el("g", {}, world);
  gPaths = el("g", {}, world);
  gItems = el("g", {}, world);
  gHandles = el("g", {}, world);
  el("rect", { class: "floor", x: xmin, y: ymin, width: xmax - xmin, height: ymax - ymin,
    "vector-effect": "non-scaling-stroke" }, gFloor);
}

function pixel() { // metres per screen pixel
  const m = world.getScreenCTM();
  return m && m.a ? 1 / Math.abs(m.a) : 0.02;
}

function toWorld(ev) {
  const p = new DOMPoint(ev.clientX, ev.clientY).matrixTransform(world.getScreenCTM().inverse());
  return { x: p.x, y: p.y };
}

// ------------------------------------------------------------------ drawing

const isWall = (name) => info.walls.includes(name);
const lockedWhy = (name) => info.locked[name] || null;
function editable(name) {
  if (lockedWhy(name)) return false;
  return !isWall(name) || $("walls").checked;
}
const boxByName = (name) => state.boxes.find((b) => b.name === name);

function badNames() {
  const bad = new Set();
  for (const p of (evalResult && evalResult.problems) || []) {
    bad.add(p.what);
    if (p.box) bad.add(p.box);
  }
  return bad;
}

let gridKey = null;
function drawGrid() {
  const key = `${$("snap").checked} ${gridStep()} ${info.bounds}`;
  if (key === gridKey) return; // 200 lines on a 10 m arena: drawn again only when they change
  gridKey = key;
  gGrid.replaceChildren();
  if (!$("snap").checked) return;
  const [xmin, ymin, xmax, ymax] = info.bounds;
  let step = gridStep();
  while ((xmax - xmin) / step + (ymax - ymin) / step > 400) step *= 2;
  const attrs = { class: "gridline", "vector-effect": "non-scaling-stroke", "stroke-width": 1 };
  for (let x = Math.ceil(xmin / step) * step; x <= xmax + 1e-9; x += step)
    el("line", { ...attrs, x1: x, y1: ymin, x2: x, y2: ymax }, gGrid);
  for (let y = Math.ceil(ymin / step) * step; y <= ymax + 1e-9; y += step)
    el("line", { ...attrs, x1: xmin, y1: y, x2: xmax, y2: y }, gGrid);
}

function boxTransform(b) { return `translate(${b.x} ${b.y}) rotate(${b.yaw})`; }

function drawBoxes(bad) {
  gBoxes.replaceChildren();
  for (const b of state.boxes) {
    const cls = ["box"];
    if (isWall(b.name)) cls.push("wall");
    if (editable(b.name)) cls.push("editable");
    if (lockedWhy(b.name)) cls.push("locked");
    if (bad.has(b.name)) cls.push("bad");
    if (selected && selected.kind === "box" && selected.name === b.name) cls.push("selected");
    const r = el("rect", { class: cls.join(" "), x: -b.hx, y: -b.hy, width: 2 * b.hx, height: 2 * b.hy,
      transform: boxTransform(b), "data-kind": "box", "data-name": b.name,
      "vector-effect": "non-scaling-stroke", "stroke-width": 1.5 }, gBoxes);
    el("title", {}, r).textContent = b.name + (lockedWhy(b.name) ? ` (locked: ${lockedWhy(b.name)})` : "");
  }
}

function drawItems(bad) {
  gItems.replaceChildren();
  const s = state.start;
  const g = state.goal;
  const rr = info.robot_radius;
  const gd = el("circle", { class: "goal-disc" + (bad.has("goal") ? " bad" : ""), cx: g.x, cy: g.y, r: g.r,
    "data-kind": "goal", "vector-effect": "non-scaling-stroke", "stroke-width": 1.5 }, gItems);
  el("title", {}, gd).textContent = "goal";
  const sd = el("circle", { class: "start-disc" + (bad.has("start") ? " bad" : ""), cx: s.x, cy: s.y, r: rr,
    "data-kind": "start", "vector-effect": "non-scaling-stroke", "stroke-width": 1.5 }, gItems);
  el("title", {}, sd).textContent = "start";
  const h = rad(s.heading);
  el("line", { class: "start-heading", x1: s.x, y1: s.y, x2: s.x + 0.35 * Math.cos(h) + rr * Math.cos(h),
    y2: s.y + 0.35 * Math.sin(h) + rr * Math.sin(h), "vector-effect": "non-scaling-stroke", "stroke-width": 2 }, gItems);
}

function drawPaths() {
  gPaths.replaceChildren();
  if (agentResult && agentResult.points && agentResult.points.length > 1) {
    el("polyline", { id: "agent-path", class: "agent-path" + (agentVersion < version ? " stale" : ""),
      points: agentResult.points.map((p) => p.join(",")).join(" "), "data-version": agentVersion,
      "vector-effect": "non-scaling-stroke", "stroke-width": 2.5 }, gPaths);
  }
  const path = evalResult && evalResult.path;
  if (path && path.points.length > 1) {
    el("polyline", { id: "shortest-path", class: "shortest", points: path.points.map((p) => p.join(",")).join(" "),
      "data-version": evalVersion, "vector-effect": "non-scaling-stroke", "stroke-width": 2.5 }, gPaths);
  }
}

function drawHandles() {
  gHandles.replaceChildren();
  if (!selected) return;
  const px = pixel();
  const hr = 6 * px;
  if (selected.kind === "box") {
    const b = boxByName(selected.name);
    if (!b) return;
    const pr = info.plan_radius;
    el("rect", { class: "inflated", x: -b.hx - pr, y: -b.hy - pr, width: 2 * (b.hx + pr), height: 2 * (b.hy + pr),
      rx: pr, transform: boxTransform(b), "vector-effect": "non-scaling-stroke", "stroke-width": 1 }, gHandles);
    if (!editable(b.name)) return;
    const g = el("g", { transform: boxTransform(b) }, gHandles);
    el("line", { class: "selected-outline", x1: 0, y1: b.hy, x2: 0, y2: b.hy + 22 * px,
      "vector-effect": "non-scaling-stroke", "stroke-width": 1 }, g);
    el("rect", { class: "handle resize", x: b.hx - hr, y: b.hy - hr, width: 2 * hr, height: 2 * hr,
      "data-kind": "resize", "vector-effect": "non-scaling-stroke", "stroke-width": 1.5 }, g);
    el("circle", { class: "handle rotate", cx: 0, cy: b.hy + 22 * px, r: hr,
      "data-kind": "rotate", "vector-effect": "non-scaling-stroke", "stroke-width": 1.5 }, g);
  } else if (selected.kind === "start") {
    const s = state.start;
    const h = rad(s.heading);
    const L = info.robot_radius + 0.35;
    el("circle", { class: "handle rotate", cx: s.x + L * Math.cos(h), cy: s.y + L * Math.sin(h), r: hr,
      "data-kind": "heading", "vector-effect": "non-scaling-stroke", "stroke-width": 1.5 }, gHandles);
  } else if (selected.kind === "goal") {
    const g = state.goal;
    el("circle", { class: "handle resize", cx: g.x + g.r, cy: g.y, r: hr, "data-kind": "radius",
      "vector-effect": "non-scaling-stroke", "stroke-width": 1.5 }, gHandles);
  }
}

function fmt(v, d = 3) { return Number.isFinite(v) ? v.toFixed(d) : "?"; }

function drawPanel() {
  const path = evalResult && evalResult.path;
  $("shortest-length").textContent = !evalResult ? "…" : path ? `${fmt(path.length)} m` : "unreachable";
  $("shortest-length").dataset.version = evalVersion;
  const list = $("problems");
  list.replaceChildren();
  const probs = (evalResult && evalResult.problems) || [];
  for (const p of probs) {
    const li = document.createElement("li");
    li.textContent = p.message;
    li.dataset.what = p.what;
    list.appendChild(li);
  }
  if (evalResult && !probs.length) {
    const li = document.createElement("li");
    li.className = "none";
    li.textContent = "no problems";
    list.appendChild(li);
  }
  const check = $("check");
  if (evalResult && evalResult.check) {
    check.textContent = (evalResult.check.ok ? "scenario check: " : "scenario check fails: ") + evalResult.check.message;
    check.className = "check" + (evalResult.check.ok ? "" : " bad");
  }
  if (agentOn) {
    const a = agentResult;
    let text = "driving…";
    if (a && a.error) text = a.error;
    else if (a) {
      text = `${a.outcome}, ${fmt(a.length)} m in ${a.steps} steps` +
        (a.path_error != null ? ` (path error ${fmt(100 * a.path_error, 1)}%)` : "");
      if (agentVersion < version) text += " (driving the new arena…)";
    }
    $("agent-info").textContent = text;
    $("agent-info").dataset.version = agentVersion;
  }
  $("undo").disabled = !undoStack.length;
  $("redo").disabled = !redoStack.length;
  const isBox = selected && selected.kind === "box";
  $("delete").disabled = !(isBox && editable(selected.name));
  $("duplicate").disabled = !isBox;
  $("save").disabled = !canSave;
  const dirty = savedJSON !== JSON.stringify(state);
  document.title = `${dirty ? "● " : ""}${info.name} · qoselm-mj studio`;
  $("title").textContent = `${info.name}${dirty ? " ●" : ""}`;
  drawFields();
}

const FIELDS = { box: [["x", "x (m)"], ["y", "y (m)"], ["hx", "half x (m)"], ["hy", "half y (m)"], ["yaw", "yaw (°)"]],
  start: [["x", "x (m)"], ["y", "y (m)"], ["heading", "heading (°)"]],
  goal: [["x", "x (m)"], ["y", "y (m)"], ["r", "radius (m)"]] };
let fieldsFor = null;

function selectedObject() {
  if (!selected) return null;
  if (selected.kind === "box") return boxByName(selected.name);
  return state[selected.kind];
}

function drawFields() {
  const form = $("fields");
  const obj = selectedObject();
  $("selection-none").hidden = !!obj;
  form.hidden = !obj;
  if (!obj) { fieldsFor = null; return; }
  const key = JSON.stringify(selected);
  if (fieldsFor !== key) {
    fieldsFor = key;
    form.replaceChildren();
    const title = document.createElement("div");
    title.style.gridColumn = "1 / 3";
    title.id = "selection-name";
    title.textContent = selected.kind === "box" ? selected.name + (lockedWhy(selected.name) ? ` (locked: ${lockedWhy(selected.name)})` : isWall(selected.name) && !editable(selected.name) ? " (a wall: tick 'walls' to edit)" : "") : selected.kind;
    form.appendChild(title);
    for (const [k, label] of FIELDS[selected.kind]) {
      const l = document.createElement("label");
      l.textContent = label;
      l.htmlFor = `field-${k}`;
      const i = document.createElement("input");
      i.id = `field-${k}`;
      i.type = "number";
      i.step = "any";
      i.dataset.key = k;
      i.disabled = selected.kind === "box" ? !editable(selected.name) : !!lockedWhy(selected.kind);
      i.addEventListener("change", onField);
      form.append(l, i);
    }
  }
  for (const i of form.querySelectorAll("input")) {
    if (document.activeElement !== i) i.value = +obj[i.dataset.key].toFixed(4);
  }
}

function onField(ev) {
  const obj = selectedObject();
  const v = Number(ev.target.value);
  const k = ev.target.dataset.key;
  if (!obj || !Number.isFinite(v)) { message("not a number", "error"); return; }
  if ((k === "hx" || k === "hy" || k === "r") && v <= 0) { message(`${k} must be positive`, "error"); return; }
  const before = clone(state);
  selectedObject()[k] = v;
  commit(before);
}

function render() {
  if (!state) return;
  const bad = badNames();
  drawGrid();
  drawBoxes(bad);
  drawItems(bad);
  drawPaths();
  drawHandles();
  drawPanel();
}

function message(text, kind = "") {
  const m = $("message");
  m.textContent = text;
  m.className = kind;
}

// ------------------------------------------------------------------ changes

function changed() {
  version += 1;
  changedAt.set(version, performance.now());
  changedAt.delete(version - 2000); // answers older than that are never drawn
  for (const k of ["path", "agent"]) if (bench[k].length > 1000) bench[k].splice(0, 500);
  render();
  evaluate();
  scheduleAgent();
}

function commit(before) { // a finished edit: one undo step
  if (same(before, state)) { render(); return; }
  undoStack.push(before);
  if (undoStack.length > 500) undoStack.shift();
  redoStack = [];
  changed();
}

function undo() {
  if (!undoStack.length) return;
  redoStack.push(clone(state));
  state = undoStack.pop();
  keepSelection();
  changed();
}

function redo() {
  if (!redoStack.length) return;
  undoStack.push(clone(state));
  state = redoStack.pop();
  keepSelection();
  changed();
}

function keepSelection() {
  if (selected && selected.kind === "box" && !boxByName(selected.name)) selected = null;
}

function select(sel) {
  selected = sel;
  render();
}

const gridStep = () => Number($("grid").value);
const snapOn = () => $("snap").checked;
const tidy = (v) => Math.round(v * 1e6) / 1e6; // 5.6, not 56 * 0.1 = 5.6000000000000005
function snapLen(v) { return tidy(snapOn() ? Math.round(v / gridStep()) * gridStep() : Math.round(v * 1e4) / 1e4); }
function snapHalf(v) {
  const s = snapOn() ? Math.round(v / (gridStep() / 2)) * (gridStep() / 2) : Math.round(v * 1e4) / 1e4;
  return Math.max(MIN_HALF, tidy(s));
}
function snapAngle(a) {
  let d = snapOn() ? Math.round(a / 15) * 15 : Math.round(a * 10) / 10;
  d = ((d + 180) % 360 + 360) % 360 - 180;
  return Object.is(d, -0) ? 0 : d;
}

function uniqueName(base) {
  const names = new Set(state.boxes.map((b) => b.name));
  for (const k of Object.keys(info.locked)) names.add(k);
  names.add("start"); names.add("goal"); names.add("floor");
  const stem = base.replace(/_\d+$/, "") || "box";
  for (let i = 1; ; i++) {
    const n = `${stem}_${i}`;
    if (!names.has(n) && n.length <= 100) return n;
  }
}

function addBox() {
  if (state.boxes.length >= info.max_boxes) { message(`at most ${info.max_boxes} boxes`, "error"); return; }
  const [xmin, ymin, xmax, ymax] = info.bounds;
  const before = clone(state);
  const b = { name: uniqueName("box"), x: snapLen((xmin + xmax) / 2), y: snapLen((ymin + ymax) / 2),
    hx: 0.25, hy: 0.25, yaw: 0, height: 0.5 };
  state.boxes.push(b);
  selected = { kind: "box", name: b.name };
  commit(before);
}

function duplicate() {
  const b = selected && selected.kind === "box" && boxByName(selected.name);
  if (!b) return;
  if (state.boxes.length >= info.max_boxes) { message(`at most ${info.max_boxes} boxes`, "error"); return; }
  const before = clone(state);
  const c = { ...clone(b), name: uniqueName(b.name), x: snapLen(b.x + 0.5), y: snapLen(b.y + 0.5) };
  state.boxes.push(c);
  selected = { kind: "box", name: c.name };
  commit(before);
}

function deleteSelected() {
  if (!selected || selected.kind !== "box") return;
  if (!editable(selected.name)) { message(`${selected.name} cannot be deleted here`, "error"); return; }
  const before = clone(state);
  state.boxes = state.boxes.filter((b) => b.name !== selected.name);
  selected = null;
  commit(before);
}

function nudge(dx, dy) {
  const obj = selectedObject();
  if (!obj || !movable()) return;
  const before = clone(state);
  obj.x = Math.round((obj.x + dx) * 1e4) / 1e4;
  obj.y = Math.round((obj.y + dy) * 1e4) / 1e4;
  commit(before);
}

function turn(d) {
  const obj = selectedObject();
  if (!obj || !movable() || selected.kind === "goal") return;
  const key = selected.kind === "box" ? "yaw" : "heading";
  const before = clone(state);
  obj[key] = snapAngle(obj[key] + d);
  commit(before);
}

function movable() {
  if (!selected) return false;
  return selected.kind === "box" ? editable(selected.name) : !lockedWhy(selected.kind);
}

// ------------------------------------------------------------------ pointer

svg.addEventListener("pointerdown", (ev) => {
  if (ev.button !== 0) return;
  const hit = ev.target.closest("[data-kind]");
  svg.focus();
  if (!hit) { select(null); return; }
  const kind = hit.dataset.kind;
  const p = toWorld(ev);
  if (kind === "box") selected = { kind: "box", name: hit.dataset.name };
  else if (kind === "start" || kind === "goal") selected = { kind };
  if (!movable()) { render(); return; }
  const obj = selectedObject();
  drag = { mode: ["box", "start", "goal"].includes(kind) ? "move" : kind, before: clone(state),
    dx: obj.x - p.x, dy: obj.y - p.y, moved: false };
  svg.setPointerCapture(ev.pointerId);
  ev.preventDefault();
  render();
});

svg.addEventListener("pointermove", (ev) => {
  if (!drag) return;
  const p = toWorld(ev);
  const obj = selectedObject();
  if (!obj) return;
  if (drag.mode === "move") {
    obj.x = snapLen(p.x + drag.dx);
    obj.y = snapLen(p.y + drag.dy);
  } else if (drag.mode === "resize") {
    const a = rad(obj.yaw);
    const lx = (p.x - obj.x) * Math.cos(a) + (p.y - obj.y) * Math.sin(a);
    const ly = -(p.x - obj.x) * Math.sin(a) + (p.y - obj.y) * Math.cos(a);
    obj.hx = snapHalf(Math.abs(lx));
    obj.hy = snapHalf(Math.abs(ly));
  } else if (drag.mode === "rotate") {
    obj.yaw = snapAngle(deg(Math.atan2(p.y - obj.y, p.x - obj.x)) - 90);
  } else if (drag.mode === "heading") {
    obj.heading = snapAngle(deg(Math.atan2(p.y - obj.y, p.x - obj.x)));
  } else if (drag.mode === "radius") {
    obj.r = Math.max(0.01, tidy(snapOn() ? Math.round(Math.hypot(p.x - obj.x, p.y - obj.y) / 0.05) * 0.05
      : Math.round(Math.hypot(p.x - obj.x, p.y - obj.y) * 1e4) / 1e4));
  }
  if (!same(drag.last, obj)) {
    drag.last = clone(obj);
    drag.moved = true;
    changed();
  }
});

function endDrag(ev) {
  if (!drag) return;
  const before = drag.before;
  drag = null;
  if (svg.hasPointerCapture(ev.pointerId)) svg.releasePointerCapture(ev.pointerId);
  if (!same(before, state)) {
    undoStack.push(before);
    if (undoStack.length > 500) undoStack.shift();
    redoStack = [];
  }
  render();
}
svg.addEventListener("pointerup", endDrag);
svg.addEventListener("pointercancel", endDrag);

// ------------------------------------------------------------------ keys

document.addEventListener("keydown", (ev) => {
  const tag = (ev.target.tagName || "").toLowerCase();
  if (tag === "input" || tag === "select" || tag === "textarea") {
    if (ev.key === "Escape") ev.target.blur();
    return;
  }
  const ctrl = ev.ctrlKey || ev.metaKey;
  const k = ev.key;
  const step = (snapOn() ? gridStep() : 0.01) * (ev.shiftKey ? 10 : 1);
  let done = true;
  if (ctrl && (k === "z" || k === "Z")) { if (ev.shiftKey) redo(); else undo(); }
  else if (ctrl && (k === "y" || k === "Y")) redo();
  else if (ctrl && (k === "d" || k === "D")) duplicate();
  else if (ctrl && (k === "s" || k === "S")) save();
  else if (ctrl) done = false;
  else if (k === "Delete" || k === "Backspace") deleteSelected();
  else if (k === "ArrowLeft") nudge(-step, 0);
  else if (k === "ArrowRight") nudge(step, 0);
  else if (k === "ArrowUp") nudge(0, step);
  else if (k === "ArrowDown") nudge(0, -step);
  else if (k === "[") turn(snapOn() ? 15 : 1);
  else if (k === "]") turn(snapOn() ? -15 : -1);
  else if (k === "Escape") select(null);
  else if (k === "a" || k === "A") addBox();
  else if (k === "g" || k === "G") { $("snap").checked = !$("snap").checked; render(); }
  else done = false;
  if (done) ev.preventDefault();
});

// ------------------------------------------------------------------ server

async function evaluate() {
  if (evalBusy) { evalAgain = true; return; }
  evalBusy = true;
  evalAgain = false;
  const v = version;
  const sent = state;
  const r = await call("evaluate", { state: sent, version: v });
  const arrived = performance.now();
  evalBusy = false;
  if (r.ok) {
    if (v > evalVersion) {
      const check = evalResult && evalResult.check;
      evalResult = r.data;
      evalResult.check = check; // the last verdict, until this arena's comes
      evalVersion = v;
      render();
      requestAnimationFrame(() => {
        bench.path.push({ version: v, ms: performance.now() - changedAt.get(v),
          response_ms: arrived - changedAt.get(v), server_ms: r.data.ms });
        document.body.dataset.pathVersion = v;
      });
    }
  } else {
    message(r.data.error || `error ${r.status}`, "error");
  }
  if (evalAgain) evaluate();
  else if (r.ok) checkFile(v, sent);
}

// `scenario check` on the edited file, after the path is drawn, for the newest arena only.
async function checkFile(v, sent) {
  if (v !== version) return;
  const r = await call("check", { state: sent });
  if (!r.ok || v !== evalVersion || !evalResult) return;
  evalResult.check = r.data.check;
  drawPanel();
  document.body.dataset.checkVersion = v;
}

function scheduleAgent() {
  if (!agentOn) return;
  clearTimeout(agentTimer);
  agentTimer = setTimeout(driveAgent, AGENT_DEBOUNCE_MS);
}

async function driveAgent() {
  const v = version;
  if (v <= agentAsked) return;
  agentAsked = v;
  drawPanel();
  const r = await call("agent", { state, version: v });
  if (!r.ok) { message(r.data.error || `error ${r.status}`, "error"); return; }
  if (r.data.superseded || v < agentVersion) return;
  agentResult = r.data;
  agentVersion = v;
  render();
  requestAnimationFrame(() => {
    bench.agent.push({ version: v, ms: performance.now() - changedAt.get(v), seconds: r.data.seconds });
    document.body.dataset.agentVersion = v;
  });
}

async function save() {
  if (!canSave) return;
  const sent = clone(state);
  const r = await call("save", { state: sent, version, session: SESSION });
  if (r.ok && r.data.skipped) {
    document.body.dataset.saves = Number(document.body.dataset.saves || 0) + 1;
    return;
  }
  if (r.ok) {
    message(r.data.message, "ok");
    $("conflict").hidden = true;
    if (r.data.info) info = r.data.info;
    if (r.data.state && same(state, sent)) {
      // The file as written (its numbers as the file holds them) is the new baseline.
      const was = JSON.stringify(state);
      state = r.data.state;
      savedJSON = JSON.stringify(state);
      if (JSON.stringify(state) !== was) changed(); else render();
    } else {
      savedJSON = JSON.stringify(sent);
      render();
    }
    document.body.dataset.saves = Number(document.body.dataset.saves || 0) + 1;
  } else {
    message(r.data.error || `error ${r.status}`, "error");
    $("conflict").hidden = !r.data.reload;
  }
}

async function reload() {
  const r = await call("reload");
  if (!r.ok) { message(r.data.error || `error ${r.status}`, "error"); return; }
  open(r.data);
  message(`reloaded ${r.data.info.file} from disk`, "ok");
  $("conflict").hidden = true;
  changed();
}

function open(data) {
  info = data.info;
  state = data.state;
  savedJSON = JSON.stringify(state);
  canSave = !data.save;
  undoStack = [];
  redoStack = [];
  selected = null;
  setupSvg();
}

async function start() {
  const r = await call("state");
  if (!r.ok) { message(r.data.error || `error ${r.status}`, "error"); return; }
  open(r.data);
  $("target").textContent = r.data.save ? r.data.save : `saves to ${r.data.target}`;
  $("target").title = $("target").textContent;
  agentOn = !!r.data.agent;
  $("agent-row").hidden = !agentOn;
  if (agentOn) $("agent-row").title = `${r.data.agent.algo}: ${r.data.agent.run}`;
  for (const [id, fn] of [["add", addBox], ["duplicate", duplicate], ["delete", deleteSelected],
    ["undo", undo], ["redo", redo], ["save", save], ["reload", reload]])
    $(id).addEventListener("click", fn);
  for (const id of ["snap", "grid", "walls"]) $(id).addEventListener("change", () => { fieldsFor = null; render(); });
  window.addEventListener("resize", render);
  changed();
  document.body.dataset.ready = "1";
}

start();
