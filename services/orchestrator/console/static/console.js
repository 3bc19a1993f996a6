// The operator console's page: draws what the console's WebSocket sends (bridge.py) and sends the
// person's actions back (server.py Action). No framework, no build step.
"use strict";

const $ = (id) => document.getElementById(id);
const shown = (el, on) => { el.style.display = on ? "" : "none"; };   // SVG elements have no "hidden"
const SVG = "http://www.w3.org/2000/svg";
const TOKEN = new URLSearchParams(location.search).get("token") || "";
const INPUT_REFRESH_MS = 100;   // a held input is re-sent this often; the console drops it after 300 ms
const ARM_SILENT_MS = 1500;     // no arm state for this long: say so
const STAGE_ORDER = ["scan", "locate", "detect", "segment", "prepare", "fuse", "refine", "confirm", "execute", "assist"];

const state = {
  ws: null, image: { w: 640, h: 480 }, liveFrame: null, showLive: true, task: null, selected: null,
  awaiting: null, inputs: [0, 0, 0], latched: false, armAt: 0, cloud: null, scene: null, grasps: [],
  yaw: -0.6, pitch: 0.9, lastEventAt: {}, scanning: null,
};
window.consoleState = state;   // for the browser tests and the latency benchmark

// ---------------------------------------------------------------- connection
function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws?token=${encodeURIComponent(TOKEN)}`);
  state.ws = ws;
  ws.onopen = () => { $("connection").textContent = "connected"; };
  ws.onclose = () => {
    $("connection").textContent = "disconnected: reconnecting…";
    releaseAll();
    setTimeout(connect, 1000);
  };
  ws.onmessage = (msg) => { state.receivedMs = Date.now(); handle(JSON.parse(msg.data)); };
}
function send(action) {
  if (state.ws && state.ws.readyState === WebSocket.OPEN) state.ws.send(JSON.stringify(action));
}

// ---------------------------------------------------------------- messages from the console
function handle(m) {
  switch (m.type) {
    case "frame": onFrame(m); break;
    case "task_image": if (state.task && m.task_id === state.task.id) { state.task.image = m; showTaskImage(); } break;
    case "event": onEvent(m); break;
    case "task_started": onTaskStarted(m); break;
    case "task_done": onTaskDone(m); break;
    case "services": m.services.forEach(onService); break;
    case "service": onService(m); break;
    case "arm": onArm(m); break;
    case "assist": onAssist(m); break;
    case "objects": onObjects(m); break;
    case "log": addLog(m); break;
    case "log_history": m.entries.forEach(addLog); break;
    case "error": addLog({ t: Date.now() / 1000, level: "error", text: m.message }); break;
  }
}

function onFrame(m) {
  state.liveFrame = m;
  if (state.showLive) setImage(m.jpeg, m.width_px, m.height_px, m.at_view0 ? "live view (view pose 0)" : "live view");
}

function setImage(src, w, h, caption) {
  $("image").src = src;
  $("image").alt = caption;
  $("no-image").hidden = true;
  if (w !== state.image.w || h !== state.image.h) {
    state.image = { w, h };
    $("overlay").setAttribute("viewBox", `0 0 ${w} ${h}`);
    $("view").style.aspectRatio = `${w} / ${h}`;
  }
  $("image-caption").textContent = caption;
  drawOverlays();
}

function showTaskImage() {
  const t = state.task;
  if (!t || !t.image) return;
  state.showLive = false;
  $("show").setAttribute("aria-pressed", "false");
  $("show").textContent = "Show the live view";
  setImage(t.image.jpeg, t.image.width_px, t.image.height_px, `task ${t.id}: view pose 0`);
}

function onTaskStarted(m) {
  state.task = { id: null, what: m.what, stages: {}, mask: null, points: null, image: null };
  clearDrawings();
  $("stages").replaceChildren();
  $("task-caption").textContent = m.what;
  $("question").textContent = "";
  setProgress(0);
  $("cancel").disabled = false;
}

function onEvent(m) {
  if (!state.task || (state.task.id !== null && state.task.id !== m.task_id)) {
    if (!state.task || m.stage === "scan") onTaskStarted({ what: `task ${m.task_id}` });
  }
  const t = state.task;
  t.id = m.task_id;
  $("cancel").disabled = false;
  if (m.mask_path) t.mask = m.mask_path;
  if (m.model_px) t.points = { px: unpack(m.model_px.uv_i16, Int16Array), colour: "#ffc800" };
  else if (m.cloud_px && !t.mask && !t.points) t.points = { px: unpack(m.cloud_px.uv_i16, Int16Array), colour: "#0078ff" };   // path a
  if (m.mask_path || m.model_px || m.cloud_px) drawOverlays();
  if (m.cloud) state.cloud = unpackCloud(m.cloud);
  if (m.scene) state.scene = unpackCloud(m.scene);
  if (m.grasps) { state.grasps = m.grasps; drawGrasps(m.grasps); }
  if (m.cloud || m.scene || m.grasps) drawCloud();
  stageRow(m);
  if (m.status === "awaiting_confirm") askConfirm(m);
  else if (m.stage === "confirm" && m.status !== "started") endConfirm();
  if (t.image && !state.showLive) showTaskImage();
  // When each event was shown (after the handler) and painted (the next frame): the latency benchmark.
  const seen = { stamp_s: m.stamp_s, received_ms: state.receivedMs, shown_ms: Date.now() };
  state.lastEventAt[`${m.task_id}/${m.stage}/${m.status}`] = seen;
  requestAnimationFrame(() => { seen.painted_ms = Date.now(); });
  const keys = Object.keys(state.lastEventAt);
  if (keys.length > 500) delete state.lastEventAt[keys[0]];
}

function stageRow(m) {
  let li = document.querySelector(`#stages li[data-stage="${m.stage}"]`);
  if (!li) {
    li = document.createElement("li");
    li.dataset.stage = m.stage;
    $("stages").append(li);
  }
  li.className = m.status;
  li.dataset.status = m.status;
  const secs = m.status === "started" || m.status === "awaiting_confirm" ? "…" : `${m.seconds.toFixed(2)} s`;
  const name = m.name ? ` (${m.name})` : "";
  li.textContent = `${m.stage}: ${m.status.replace("_", " ")} ${secs}${name}${m.message ? " — " + m.message : ""}`;
  const rank = STAGE_ORDER.indexOf(m.stage);
  if (m.status === "done" && rank >= 0) setProgress(Math.round(100 * (rank + 1) / (STAGE_ORDER.length - 1)));
}

function setProgress(pct) {
  pct = Math.min(100, pct);
  $("progress").setAttribute("aria-valuenow", String(pct));
  $("progress-fill").style.width = `${pct}%`;
}

function askConfirm(m) {
  state.awaiting = m.task_id;
  const r = (m.grasps || []).find((g) => g.which === "refined");
  const where = r ? ` at (${r.position_m.map((c) => c.toFixed(3)).join(", ")}) m, score ${r.score.toFixed(2)}` : "";
  $("question").textContent = `Execute the refined grasp${where}? Green: refined, red: initial.`;
  $("approve").disabled = false;
  $("veto").disabled = false;
  $("approve").focus();
}

function endConfirm() {
  state.awaiting = null;
  $("approve").disabled = true;
  $("veto").disabled = true;
  $("question").textContent = "";
}

function onTaskDone(m) {
  endConfirm();
  $("cancel").disabled = true;
  const t = state.task || {};
  t.done = m;
  $("task-caption").textContent = `${m.success ? "success" : "no success"} on path ${m.path}`;
  $("question").textContent = m.message;
  if (m.success) setProgress(100);
}

function onService(m) {
  const body = $("services").tBodies[0];
  let row = body.querySelector(`tr[data-service="${m.service}"]`);
  if (!row) {
    row = document.createElement("tr");
    row.dataset.service = m.service;
    row.innerHTML = "<th scope='row'></th><td></td><td></td>";
    body.append(row);
  }
  row.dataset.alive = m.alive ? "yes" : "no";
  row.cells[0].textContent = m.service;
  row.cells[1].textContent = m.machine || "–";
  row.cells[2].textContent = m.alive ? (m.status || "alive") : (m.status || "not running");
  row.cells[2].className = m.alive ? "alive" : "dead";
  const dead = [...body.rows].filter((r) => r.dataset.alive === "no" && r.cells[2].textContent.startsWith("DEAD"))
    .map((r) => r.dataset.service);
  $("alarm").hidden = dead.length === 0;
  $("alarm").textContent = dead.length ? `Service down: ${dead.join(", ")}. The arm stops when motion or its commander is gone.` : "";
}

function onArm(m) {
  state.armAt = Date.now();
  state.arm = m;
  const p = m.position_m.map((c) => c.toFixed(3)).join(", ");
  $("arm").textContent = `arm: ${m.mode}${m.moving ? " (moving)" : ""}, gripper at (${p}) m, opening ` +
    `${(m.gripper_width_m * 1000).toFixed(1)} mm${m.holding ? ", holding something" : ""}${m.protective_stop ? ", PROTECTIVE STOP" : ""}`;
}
setInterval(() => { if (state.armAt && Date.now() - state.armAt > ARM_SILENT_MS) $("arm").textContent = "arm: no state (driver silent)"; }, 500);

function onAssist(m) {
  state.assist = m;
  $("assist-mode").textContent = m.active ? m.mode : "off";
  $("assist-note").textContent = m.active ? m.note : "Not active.";
  $("assist-switch").textContent = m.last_switch ? `last switch: ${m.last_switch}` : "";
  document.querySelectorAll(".channel button").forEach((b) => {
    const c = m.channels[b.dataset.channel], sign = b.dataset.value === "1" ? "+" : "−";
    const text = b.dataset.value === "1" ? c.plus : c.minus;
    b.textContent = m.active ? `c${+b.dataset.channel + 1} ${sign}: ${text}` : `c${+b.dataset.channel + 1} ${sign}`;
  });
}

function onObjects(m) {
  const box = $("objects");
  box.replaceChildren();
  if (!m.names.length) {
    const p = document.createElement("p");
    p.className = "hint";
    p.textContent = m.note || "The object database is empty.";
    box.append(p);
  }
  for (const name of m.names) {
    const b = document.createElement("button");
    b.textContent = `Pick the ${name}`;
    b.dataset.object = name;
    b.addEventListener("click", () => send({ type: "pick", object: name }));
    box.append(b);
  }
}

function addLog(e) {
  const li = document.createElement("li");
  li.className = e.level;
  li.textContent = `${new Date(e.t * 1000).toLocaleTimeString()} ${e.text}`;
  $("log").prepend(li);
  while ($("log").children.length > 300) $("log").lastChild.remove();
}

// ---------------------------------------------------------------- drawing (Fig. 7.2, 4.8, 7.3)
// The task's drawings over its image: shown with the task image only, never over the live view.
function drawOverlays() {
  const t = state.task, on = !state.showLive && t;
  $("mask").setAttribute("d", on && t.mask ? t.mask : "");
  $("mask").classList.toggle("outline", !!(on && t.points));   // the model's dots show through
  const canvas = $("points"), ctx = canvas.getContext("2d");
  if (canvas.width !== state.image.w || canvas.height !== state.image.h) { canvas.width = state.image.w; canvas.height = state.image.h; }
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  if (on && t.points) {
    ctx.fillStyle = t.points.colour;
    const p = t.points.px;
    for (let k = 0; k < p.length; k += 2) ctx.fillRect(p[k] - 1, p[k + 1] - 1, 3, 3);
  }
  $("grasps").style.display = on ? "" : "none";
}

function clearDrawings() {
  $("grasps").replaceChildren();
  if (state.task) { state.task.mask = null; state.task.points = null; }
  drawOverlays();
  state.grasps = []; state.cloud = null; state.scene = null;
  drawCloud();
}

function svgLine(x1, y1, x2, y2, colour, cls) {
  const l = document.createElementNS(SVG, "line");
  l.setAttribute("x1", x1); l.setAttribute("y1", y1); l.setAttribute("x2", x2); l.setAttribute("y2", y2);
  l.setAttribute("stroke", colour);
  if (cls) l.setAttribute("class", cls);
  return l;
}

function drawGrasps(grasps) {
  const root = $("grasps");
  root.replaceChildren();
  for (const g of grasps) {
    const group = document.createElementNS(SVG, "g");
    group.setAttribute("class", `grasp ${g.which}`);
    group.dataset.which = g.which;
    for (const box of g.boxes) {
      const b = document.createElementNS(SVG, "g");
      b.dataset.box = box.name;
      for (const [x1, y1, x2, y2] of box.edges_px) b.append(svgLine(x1, y1, x2, y2, g.colour, "edge"));
      group.append(b);
    }
    const [[ax, ay], [bx, by]] = g.fingertips_px;
    group.append(svgLine(ax, ay, bx, by, g.colour, "tips"));
    const label = document.createElementNS(SVG, "text");
    label.setAttribute("x", g.centre_px[0] + 12); label.setAttribute("y", g.centre_px[1] - 12);
    label.textContent = g.which;
    group.append(label);
    root.append(group);
  }
}

// Binary arrays as the console sends them (drawing.py): little-endian, base64.
function unpack(b64, Type) {
  const text = atob(b64), bytes = new Uint8Array(text.length);
  for (let i = 0; i < text.length; i++) bytes[i] = text.charCodeAt(i);
  return new Type(bytes.buffer);
}
function unpackCloud(c) { return { frame: c.frame, total: c.total, xyz: unpack(c.xyz_f32, Float32Array) }; }

// A turntable view of the clouds (orthographic): enough to judge the grasps around the object.
function drawCloud() {
  const canvas = $("cloud"), ctx = canvas.getContext("2d");
  ctx.fillStyle = "#101010"; ctx.fillRect(0, 0, canvas.width, canvas.height);
  const main = state.cloud || state.scene;
  if (!main) { $("cloud-summary").textContent = "no cloud yet"; return; }
  const centre = [0, 1, 2].map((i) => { let s = 0; for (let k = i; k < main.xyz.length; k += 3) s += main.xyz[k]; return 3 * s / main.xyz.length; });
  const cy = Math.cos(state.yaw), sy = Math.sin(state.yaw), cp = Math.cos(state.pitch), sp = Math.sin(state.pitch);
  const view = (p) => {
    const x = p[0] - centre[0], y = p[1] - centre[1], z = p[2] - centre[2];
    const xr = cy * x - sy * y, yr = sy * x + cy * y;
    return [xr, -(cp * z - sp * yr)];
  };
  const scale = canvas.height / 0.35;   // 35 cm across
  const toPx = (p) => { const [u, v] = view(p); return [canvas.width / 2 + u * scale, canvas.height / 2 + v * scale]; };
  const dots = (c, colour) => {   // toPx written out: thousands of points per frame
    ctx.fillStyle = colour;
    const x0 = canvas.width / 2, y0 = canvas.height / 2, p = c.xyz;
    for (let k = 0; k < p.length; k += 3) {
      const x = p[k] - centre[0], y = p[k + 1] - centre[1], z = p[k + 2] - centre[2];
      const yr = sy * x + cy * y;
      ctx.fillRect(x0 + (cy * x - sy * y) * scale - 1, y0 - (cp * z - sp * yr) * scale - 1, 2, 2);
    }
  };
  if (state.scene) dots(state.scene, "#7a7a7a");
  if (state.cloud) dots(state.cloud, "#4da3ff");
  for (const g of state.grasps) {
    ctx.strokeStyle = g.colour; ctx.lineWidth = 2; ctx.setLineDash(g.which === "initial" ? [6, 4] : []);
    for (const box of g.boxes) {
      const c = box.corners_m;
      for (let i = 0; i < 8; i++) for (const bit of [1, 2, 4]) {
        if (i & bit) continue;
        const [u1, v1] = toPx(c[i]), [u2, v2] = toPx(c[i | bit]);
        ctx.beginPath(); ctx.moveTo(u1, v1); ctx.lineTo(u2, v2); ctx.stroke();
      }
    }
  }
  ctx.setLineDash([]);
  const parts = [];
  if (state.cloud) parts.push(`object cloud: ${state.cloud.total} points`);
  if (state.scene) parts.push(`scene: ${state.scene.total} points`);
  for (const g of state.grasps) parts.push(`${g.which} grasp at (${g.position_m.map((c) => c.toFixed(3)).join(", ")}) m`);
  $("cloud-summary").textContent = parts.join("; ") + " (points thinned for display)";
}

(function turntable() {
  const canvas = $("cloud");
  let drag = null;
  canvas.addEventListener("pointerdown", (e) => { drag = [e.clientX, e.clientY]; canvas.setPointerCapture(e.pointerId); });
  canvas.addEventListener("pointermove", (e) => {
    if (!drag) return;
    state.yaw += (e.clientX - drag[0]) * 0.01; state.pitch += (e.clientY - drag[1]) * 0.01;
    drag = [e.clientX, e.clientY]; drawCloud();
  });
  canvas.addEventListener("pointerup", () => { drag = null; });
  canvas.addEventListener("keydown", (e) => {
    const turn = { ArrowLeft: [-0.15, 0], ArrowRight: [0.15, 0], ArrowUp: [0, -0.15], ArrowDown: [0, 0.15] }[e.key];
    if (!turn) return;
    state.yaw += turn[0]; state.pitch += turn[1]; drawCloud(); e.preventDefault(); e.stopPropagation();
  });
})();

// ---------------------------------------------------------------- selecting an object
function select(u, v) {
  state.selected = { u: Math.round(u), v: Math.round(v), frame_id: state.liveFrame ? state.liveFrame.frame_id : null };
  const { w, h } = state.image;
  shown($("cross"), true);
  const set = (el, a) => Object.entries(a).forEach(([k, val]) => el.setAttribute(k, val));
  set($("cross-h"), { x1: u - 25, y1: v, x2: u + 25, y2: v });
  set($("cross-v"), { x1: u, y1: v - 25, x2: u, y2: v + 25 });
  set($("cross-c"), { cx: u, cy: v });
  $("pick").disabled = false;
  $("assist-here").disabled = false;
  $("selection").textContent = `Selected pixel (${state.selected.u}, ${state.selected.v}) of the ${w}×${h} image: ` +
    `press "Pick the selected object" (P) or "Steer it myself".`;
}

$("view").addEventListener("click", (e) => {
  const r = $("view").getBoundingClientRect();
  if (!state.showLive) showLive();
  select((e.clientX - r.left) * state.image.w / r.width, (e.clientY - r.top) * state.image.h / r.height);
});
$("view").addEventListener("keydown", (e) => {
  const step = e.shiftKey ? 2 : 20;
  const move = { ArrowLeft: [-step, 0], ArrowRight: [step, 0], ArrowUp: [0, -step], ArrowDown: [0, step] }[e.key];
  if (move) {
    const s = state.selected || { u: state.image.w / 2, v: state.image.h / 2 };
    select(Math.min(state.image.w - 1, Math.max(0, s.u + move[0])), Math.min(state.image.h - 1, Math.max(0, s.v + move[1])));
    e.preventDefault();
  } else if (e.key === "Enter" && state.selected) { pickSelected(false); e.preventDefault(); }
});

function pickSelected(assisted) {
  if (!state.selected) return;
  send({ type: "pick", u: state.selected.u, v: state.selected.v, frame_id: state.selected.frame_id, assisted });
  $("pick").disabled = true; $("assist-here").disabled = true;
  shown($("cross"), false);
}

function showLive() {
  state.showLive = true;
  $("show").setAttribute("aria-pressed", "true");
  $("show").textContent = "Show the task image";
  if (state.liveFrame) onFrame(state.liveFrame);
}

// ---------------------------------------------------------------- buttons
$("stop").addEventListener("click", () => { releaseAll(); send({ type: "stop" }); });
$("look").addEventListener("click", () => { showLive(); send({ type: "look" }); });
$("pick").addEventListener("click", () => pickSelected(false));
$("assist-here").addEventListener("click", () => pickSelected(true));
$("show").addEventListener("click", () => { if (state.showLive && state.task && state.task.image) showTaskImage(); else showLive(); });
$("approve").addEventListener("click", () => { if (state.awaiting) send({ type: "confirm", task_id: state.awaiting, accept: true }); endConfirm(); });
$("veto").addEventListener("click", () => { if (state.awaiting) send({ type: "confirm", task_id: state.awaiting, accept: false }); endConfirm(); });
$("cancel").addEventListener("click", () => send({ type: "cancel" }));
$("reset").addEventListener("click", () => { clearDrawings(); send({ type: "reset" }); });
$("release").addEventListener("click", () => send({ type: "release" }));
$("contrast").addEventListener("click", () => {
  const on = document.body.classList.toggle("contrast");
  $("contrast").setAttribute("aria-pressed", String(on));
});

// ---------------------------------------------------------------- the three inputs (sec. 7.2)
const KEYS = { a: [0, -1], d: [0, 1], w: [1, -1], s: [1, 1], q: [2, -1], e: [2, 1] };
function hold(channel, value) {
  state.inputs[channel] = value;
  document.querySelectorAll(`.channel button[data-channel="${channel}"]`).forEach((b) =>
    b.classList.toggle("held", value !== 0 && +b.dataset.value === value));
  send({ type: "teleop", channels: state.inputs });
}
function releaseAll() {
  state.latched = false;
  [0, 1, 2].forEach((c) => { if (state.inputs[c]) hold(c, 0); });
}
setInterval(() => { if (state.inputs.some((c) => c !== 0)) send({ type: "teleop", channels: state.inputs }); }, INPUT_REFRESH_MS);

document.querySelectorAll(".channel button").forEach((b) => {
  const c = +b.dataset.channel, v = +b.dataset.value;
  b.addEventListener("pointerdown", (e) => { if (!state.scanning) { hold(c, v); b.setPointerCapture(e.pointerId); } });
  for (const end of ["pointerup", "pointercancel", "lostpointercapture"]) b.addEventListener(end, () => { if (!state.latched) hold(c, 0); });
  b.addEventListener("keydown", (e) => { if ((e.key === "Enter" || e.key === " ") && !e.repeat && !state.scanning) { hold(c, v); e.preventDefault(); } });
  b.addEventListener("keyup", (e) => { if ((e.key === "Enter" || e.key === " ") && !state.scanning) hold(c, 0); });
});

document.addEventListener("keydown", (e) => {
  if (e.key === "Escape") { releaseAll(); send({ type: "stop" }); e.preventDefault(); return; }
  if (state.scanning && (e.key === " " || e.key === "Enter")) { scanKey(e.key); e.preventDefault(); return; }
  if (e.target.tagName === "SELECT" || e.ctrlKey || e.altKey || e.metaKey) return;
  const k = e.key.toLowerCase();
  if (KEYS[k]) { if (!e.repeat) hold(...KEYS[k]); e.preventDefault(); return; }
  const shortcut = { l: "look", p: "pick", y: "approve", n: "veto", c: "cancel" }[k];
  if (shortcut && !$(shortcut).disabled) { $(shortcut).click(); e.preventDefault(); }
});
document.addEventListener("keyup", (e) => {
  const k = e.key.toLowerCase();
  if (KEYS[k] && state.inputs[KEYS[k][0]] === KEYS[k][1]) hold(KEYS[k][0], 0);
});
window.addEventListener("blur", releaseAll);   // a key held while the page loses focus is released

// ---------------------------------------------------------------- switch scanning
// One switch (Space): the highlight steps by itself and the switch selects. Two switches: Space
// steps, Enter selects. First the groups (STOP always first), then the group's buttons; a channel
// button selected in scanning mode stays held until the next switch press; the camera image is
// chosen by two sweeps (a line down the image, then across it).
function scanItems() {
  if (state.scanning.group === null) return [$("stop"), ...document.querySelectorAll(".scan-group")];
  const group = state.scanning.group;
  const inside = group.id === "camera" ? [$("view"), ...group.querySelectorAll("button")] : [...group.querySelectorAll("button")];
  return [$("stop"), ...inside.filter((b) => !b.disabled && b.offsetParent !== null), "back"];
}
function scanShow() {
  document.querySelectorAll(".scan-highlight").forEach((el) => el.classList.remove("scan-highlight"));
  const s = state.scanning;
  if (!s || s.sweep) return;
  const items = scanItems();
  s.index %= items.length;
  const item = items[s.index];
  const el = item === "back" ? s.group : item;
  el.classList.add("scan-highlight");
  el.scrollIntoView({ block: "nearest" });
  $("selection").textContent = `scanning: ${item === "back" ? "back to the groups" : (el.getAttribute("aria-label") || el.textContent).trim().slice(0, 60)}`;
}
function scanStep() { if (state.scanning && !state.scanning.sweep) { state.scanning.index++; scanShow(); } }
function scanKey(key) {
  const s = state.scanning;
  if (state.latched) { releaseAll(); return; }   // any switch press lets go of a latched input
  if (s.sweep) { sweepSelect(); return; }
  if ($("switches").value === "2" && key === " ") { scanStep(); restartScanTimer(); return; }
  const items = scanItems(), item = items[s.index % items.length];
  if (item === $("stop")) { $("stop").click(); s.group = null; s.index = 0; }
  else if (item === "back") { s.group = null; s.index = 0; }
  else if (s.group === null) { s.group = item; s.index = 1; }
  else if (item === $("view")) { startSweep(); return; }
  else if (item.closest(".channel")) { hold(+item.dataset.channel, +item.dataset.value); state.latched = true; }
  else { item.click(); s.group = null; s.index = 0; }
  scanShow(); restartScanTimer();
}
function restartScanTimer() {
  const s = state.scanning;
  if (!s) return;
  clearInterval(s.timer);
  if ($("switches").value === "1") s.timer = setInterval(() => { if (s.sweep) sweepStep(); else if (!state.latched) scanStep(); }, +$("scan-speed").value);
  else if (s.sweep) s.timer = setInterval(sweepStep, +$("scan-speed").value / 6);
}
function startSweep() {
  state.scanning.sweep = { axis: "v", at: 0 };
  if (!state.showLive) showLive();
  shown($("sweep"), true);
  scanShow(); sweepDraw();
  clearInterval(state.scanning.timer);
  state.scanning.timer = setInterval(sweepStep, +$("scan-speed").value / 6);
  $("selection").textContent = "a line sweeps down the image: press the switch when it crosses the object";
}
function sweepStep() {
  const sw = state.scanning.sweep, size = sw.axis === "v" ? state.image.h : state.image.w;
  sw.at = (sw.at + size / 24) % size; sweepDraw();
}
function sweepDraw() {
  const sw = state.scanning.sweep, { w, h } = state.image, l = $("sweep");
  if (sw.axis === "v") { l.setAttribute("x1", 0); l.setAttribute("x2", w); l.setAttribute("y1", sw.at); l.setAttribute("y2", sw.at); }
  else { l.setAttribute("y1", 0); l.setAttribute("y2", h); l.setAttribute("x1", sw.at); l.setAttribute("x2", sw.at); }
}
function sweepSelect() {
  const s = state.scanning, sw = s.sweep;
  if (sw.axis === "v") { sw.v = sw.at; sw.axis = "u"; sw.at = 0; sweepDraw();
    $("selection").textContent = "now a line sweeps across: press when it crosses the object"; return; }
  shown($("sweep"), false);
  s.sweep = null;
  select(sw.at, sw.v);
  s.index = scanItems().indexOf($("pick"));   // next: the pick button
  scanShow(); restartScanTimer();
}
$("scanning").addEventListener("click", () => {
  if (state.scanning) { clearInterval(state.scanning.timer); state.scanning = null; releaseAll(); scanShow();
    $("scanning").setAttribute("aria-pressed", "false"); $("selection").textContent = "switch scanning off"; return; }
  state.scanning = { group: null, index: 0, timer: null, sweep: null };
  $("scanning").setAttribute("aria-pressed", "true");
  scanShow(); restartScanTimer();
});
$("switches").addEventListener("change", restartScanTimer);
$("scan-speed").addEventListener("change", restartScanTimer);

drawCloud();
connect();
