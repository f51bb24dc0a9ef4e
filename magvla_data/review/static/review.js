// magvla review: the episode list, one episode's video, timeline and speed, and the decisions.
// One time (view.t, seconds from the episode start) drives the frame, the timeline and the speed cursors:
// seeking in any of them moves the others. Decisions go to the server, which writes them through magvla's own
// curation code; the page polls /api/version and refreshes when anything changed (the CLI included).
"use strict";

const TOKEN = new URLSearchParams(location.search).get("token") || "";
const COLUMNS = ["key", "task", "status", "frames", "duration_s", "label_confidence", "switch_time_s", "trim",
  "reject_reason", "dropped_frames", "camera_stalls", "stalls", "operator", "seed", "intervention", "duplicate_of",
  "flags"];
const HEAD = { key: "episode", duration_s: "s", label_confidence: "conf", switch_time_s: "switch s",
  reject_reason: "reject reason", dropped_frames: "dropped", camera_stalls: "cam stalls", intervention: "interv.",
  duplicate_of: "duplicate of" };
const ARM_COLOURS = { left: "#17becf", right: "#ff7f0e" };

const list = { rows: [], version: null, checked: null, selected: null };
const view = { data: null, t: 0, frame: -1, playing: false, playFrom: 0, playAt: 0, image: null,
  loading: false, wanted: -1, dragging: null };

const $ = (id) => document.getElementById(id);

async function api(path, body) {
  const init = body === undefined ? {} : {
    method: "POST", body: JSON.stringify(body),
    headers: { "Content-Type": "application/json", "X-Magvla-Token": TOKEN },
  };
  const sep = path.includes("?") ? "&" : "?";
  const response = await fetch(path + (body === undefined ? `${sep}token=${encodeURIComponent(TOKEN)}` : ""), init);
  const data = await response.json();
  if (!response.ok) throw new Error(data.error || response.statusText);
  return data;
}

function say(message, error = false) {
  const status = $("status");
  status.textContent = message;
  status.className = error ? "error" : "";
}

function fmt(v) {
  if (v === null || v === undefined) return "";
  if (typeof v === "boolean") return v ? "yes" : "";
  if (typeof v === "number") return Number.isInteger(v) ? String(v) : v.toFixed(2);
  if (Array.isArray(v)) return v.map((x) => (typeof x === "number" ? x.toFixed(2) : String(x))).join(v.length && typeof v[0] === "number" ? "-" : "; ");
  return String(v);
}

// -- the list ------------------------------------------------------------------------------------------------
async function loadRows() {
  const data = await api("/api/episodes");
  list.rows = data.episodes;
  list.version = data.version;
  list.checked = data.checked;
  $("sessions").textContent = data.sessions.join(", ");
  const flagged = data.episodes.filter((r) => r.flags.length).length;
  $("progress").textContent = data.check_error ? data.check_error
    : data.checked < data.to_check ? `checking episodes ${data.checked}/${data.to_check}`
    : `${data.episodes.length} episodes, ${flagged} flagged`;
  renderRows();
  return data;
}

function visibleRows() {
  const words = $("filter").value.toLowerCase().split(/\s+/).filter(Boolean);
  const flaggedOnly = $("flagged-only").checked;
  return list.rows.filter((r) => {
    if (flaggedOnly && !r.flags.length) return false;
    const text = COLUMNS.map((c) => fmt(r[c])).join(" ").toLowerCase();
    return words.every((w) => text.includes(w));
  });
}

function renderRows() {
  const thead = $("episodes").tHead;
  if (!thead.rows.length) {
    const tr = thead.insertRow();
    for (const c of COLUMNS) tr.insertCell().outerHTML = `<th>${HEAD[c] || c}</th>`;
  }
  const tbody = $("episodes").tBodies[0];
  tbody.replaceChildren();
  for (const r of visibleRows()) {
    const tr = tbody.insertRow();
    tr.dataset.key = r.key;
    tr.dataset.session = r.session_id;
    tr.dataset.index = r.index;
    tr.className = (r.flags.length ? "flagged" : "") + (isSelected(r) ? " selected" : "");
    for (const c of COLUMNS) {
      const td = tr.insertCell();
      td.textContent = c === "reject_reason" && r.status === "damaged" ? r.problems.join("; ") : fmt(r[c]);
      if (c === "flags") td.className = "flags";
    }
    tr.addEventListener("click", () => select(r.session_id, r.index));
  }
}

const isSelected = (r) => list.selected && list.selected[0] === r.session_id && list.selected[1] === r.index;

function step(offset) {
  const rows = visibleRows();
  if (!rows.length) return;
  const at = rows.findIndex(isSelected);
  const next = rows[Math.min(Math.max(at + offset, 0), rows.length - 1)];
  select(next.session_id, next.index);
}

// -- one episode ---------------------------------------------------------------------------------------------
async function select(session, index, keepTime = false) {
  list.selected = [session, index];
  renderRows();
  let data;
  try {
    data = await api(`/api/episodes/${session}/${index}`);
  } catch (err) {
    view.data = null;
    $("episode-title").textContent = `episode ${index}`;
    $("episode-flags").textContent = "";
    say(err.message, true);
    draw();
    return;
  }
  const t = keepTime && view.data ? view.t : (data.trim ? data.trim[0] : 0);
  view.data = data;
  view.frame = -1;
  const row = data.row;
  $("episode-title").textContent = `${row.key} - task ${row.task}, ${row.status}, ${row.duration_s.toFixed(2)} s` +
    (data.read_only ? " (being recorded: read-only)" : "");
  $("episode-flags").textContent = [...row.flags, ...data.problems.map((p) => `damaged: ${p}`)].join("; ");
  $("view").classList.toggle("readonly", data.read_only);
  $("seek").max = String(Math.max(data.duration_s, 0.001));
  if (!keepTime) say("");
  seek(t);
}

function frameAt(t) {
  const times = view.data.frame_s;
  let lo = 0, hi = times.length - 1;
  if (hi < 0) return -1;
  while (lo < hi) {
    const mid = (lo + hi + 1) >> 1;
    if (times[mid] <= t + 1e-6) lo = mid; else hi = mid - 1;
  }
  return lo;
}

function seek(t) {
  if (!view.data) return;
  view.t = Math.min(Math.max(t, 0), view.data.duration_s);
  $("seek").value = String(view.t);
  $("time").textContent = `${view.t.toFixed(2)} s`;
  const k = frameAt(view.t);
  if (k !== view.frame) requestFrame(k);
  draw();
}

function requestFrame(k) {
  view.wanted = k;
  if (view.loading || k < 0) return;
  view.loading = true;
  const [session, index] = list.selected;
  const image = new Image();
  image.onload = () => {
    view.loading = false;
    view.image = image;
    view.frame = k;
    draw();
    if (view.wanted !== k) requestFrame(view.wanted);
  };
  image.onerror = () => {
    view.loading = false;
    say(`frame ${k} could not be loaded`, true);
  };
  image.src = `/api/episodes/${session}/${index}/frames/${k}?token=${encodeURIComponent(TOKEN)}`;
}

function play(on) {
  if (!view.data) return;
  view.playing = on === undefined ? !view.playing : on;
  if (view.playing && view.t >= view.data.duration_s - 1e-3) seek(0);
  view.playFrom = view.t;
  view.playAt = performance.now();
  $("play").textContent = view.playing ? "pause" : "play";
  if (view.playing) requestAnimationFrame(tick);
}

function tick(now) {
  if (!view.playing || !view.data) return;
  const t = view.playFrom + (now - view.playAt) / 1000;
  seek(t);
  if (t >= view.data.duration_s) play(false); else requestAnimationFrame(tick);
}

// -- drawing -------------------------------------------------------------------------------------------------
function draw() {
  drawFrame();
  drawTimeline();
  drawSpeed();
}

function valueAt(times, values, t) {
  let lo = 0, hi = times.length - 1;
  while (lo < hi) {
    const mid = (lo + hi + 1) >> 1;
    if (times[mid] <= t) lo = mid; else hi = mid - 1;
  }
  return values[lo];
}

function drawFrame() {
  // the frame and both arms' paths in one view: the magnets sit outside the microscope's field, so the view is
  // the union of the image and the paths (in pixels where the rig calibrates ticks, else beside the image)
  const canvas = $("frame");
  const g = canvas.getContext("2d");
  g.fillStyle = "#111";
  g.fillRect(0, 0, canvas.width, canvas.height);
  if (!view.data) return;
  const [w, h] = view.image ? [view.image.naturalWidth, view.image.naturalHeight] : [1280, 960];
  const paths = Object.entries(view.data.paths);
  let toImage = (p) => p;
  if (!view.data.paths_in_pixels) {  // ticks: fit the paths into a box beside the image
    const all = paths.flatMap(([, p]) => p.xy);
    const xs = all.map((p) => p[0]), ys = all.map((p) => p[1]);
    const [x0, y0] = [Math.min(...xs), Math.min(...ys)];
    const s = all.length ? 0.9 * h / Math.max(Math.max(...xs) - x0, Math.max(...ys) - y0, 1) : 1;
    toImage = (p) => [w * 1.05 + (p[0] - x0) * s, h * 0.05 + (p[1] - y0) * s];
  }
  let [bx0, by0, bx1, by1] = [0, 0, w, h];
  for (const [, path] of paths) for (const p of path.xy) {
    const [x, y] = toImage(p);
    bx0 = Math.min(bx0, x); by0 = Math.min(by0, y); bx1 = Math.max(bx1, x); by1 = Math.max(by1, y);
  }
  const margin = 12;
  const scale = Math.min((canvas.width - 2 * margin) / (bx1 - bx0), (canvas.height - 2 * margin) / (by1 - by0));
  const map = (p) => { const [x, y] = toImage(p); return [margin + (x - bx0) * scale, margin + (y - by0) * scale]; };
  if (view.image) g.drawImage(view.image, margin + (0 - bx0) * scale, margin + (0 - by0) * scale, w * scale, h * scale);
  g.strokeStyle = "#555";
  g.strokeRect(margin + (0 - bx0) * scale, margin + (0 - by0) * scale, w * scale, h * scale);
  g.font = "12px system-ui";
  g.fillStyle = "#ccc";
  g.fillText(view.data.paths_in_pixels ? "arm paths: magnet positions in the image frame" : "arm paths in ticks (no tick-to-pixel calibration)", 8, canvas.height - 8);
  for (const [arm, path] of paths) {
    g.strokeStyle = ARM_COLOURS[arm];
    g.lineWidth = 2;
    g.beginPath();
    path.xy.forEach((p, i) => { const [x, y] = map(p); if (i) g.lineTo(x, y); else g.moveTo(x, y); });
    g.stroke();
    const [x, y] = map(valueAt(path.t_s, path.xy, view.t));
    g.fillStyle = ARM_COLOURS[arm];
    g.beginPath();
    g.arc(x, y, 6, 0, 2 * Math.PI);
    g.fill();
    g.fillText(arm, x + 8, y - 8);
  }
}

const PAD = 70;
const xOf = (canvas, t) => PAD + (canvas.width - PAD - 10) * (t / Math.max(view.data.duration_s, 1e-3));
const tOf = (canvas, x) => ((x - PAD) / (canvas.width - PAD - 10)) * view.data.duration_s;

function phaseBand(g, canvas, changes, y, h, colours) {
  changes.forEach(([t, phase], i) => {
    const end = i + 1 < changes.length ? changes[i + 1][0] : view.data.duration_s;
    g.fillStyle = colours[phase];
    g.fillRect(xOf(canvas, t), y, xOf(canvas, end) - xOf(canvas, t), h);
  });
}

function switchTime() {
  const labels = view.data && view.data.labels;
  return labels ? labels.switch_time_s : null;
}

function drawTimeline() {
  const canvas = $("timeline");
  const g = canvas.getContext("2d");
  g.clearRect(0, 0, canvas.width, canvas.height);
  if (!view.data) return;
  const d = view.data;
  g.font = "11px system-ui";
  g.fillStyle = "#333";
  if (d.trim) {  // the kept span
    g.fillStyle = "#e8f5e9";
    g.fillRect(xOf(canvas, d.trim[0]), 0, xOf(canvas, d.trim[1]) - xOf(canvas, d.trim[0]), canvas.height);
  }
  const colours = ["#9ecae1", "#3182bd"];
  g.fillStyle = "#333";
  g.fillText("labels", 4, 28);
  if (d.labels) {
    phaseBand(g, canvas, d.labels.changes, 16, 20, colours);
    g.fillStyle = "#333";
    g.fillText(`confidence ${d.labels.confidence}` + (d.labels.low_confidence ? " (low)" : "") + ` - ${d.labels.source}`, PAD, 12);
  } else {
    g.fillText("no labels (run magvla label-phases)", PAD, 30);
  }
  g.fillStyle = "#333";
  g.fillText("simulator", 4, 62);
  if (d.ground_truth) phaseBand(g, canvas, d.ground_truth, 50, 20, ["#c7e9c0", "#31a354"]);
  else g.fillText("(a real session)", PAD, 64);
  g.fillStyle = "#333";
  g.fillText("stalls, drops", 4, 96);
  for (const m of d.marks) {
    g.fillStyle = m.kind === "dropped_frames" ? "#f39c12" : "#c0392b";
    const x = xOf(canvas, m.t_s);
    g.fillRect(x, 84, Math.max(xOf(canvas, m.t_s + (m.duration_s || 0)) - x, 2), 18);
  }
  const sw = view.dragging !== null ? view.dragging : switchTime();
  if (sw !== null && sw !== undefined) {  // the switch, draggable
    g.strokeStyle = "#d62728";
    g.lineWidth = 3;
    g.beginPath();
    g.moveTo(xOf(canvas, sw), 14);
    g.lineTo(xOf(canvas, sw), 40);
    g.stroke();
  }
  if (d.override_switch_s !== null) {
    g.fillStyle = "#d62728";
    g.fillText("override", xOf(canvas, d.override_switch_s) + 4, 46);
  }
  for (let t = 0; t <= d.duration_s; t += d.duration_s > 30 ? 10 : 5) {
    g.fillStyle = "#666";
    g.fillText(`${t}s`, xOf(canvas, t) - 6, canvas.height - 4);
  }
  cursor(g, canvas);
}

function drawSpeed() {
  const canvas = $("speed");
  const g = canvas.getContext("2d");
  g.clearRect(0, 0, canvas.width, canvas.height);
  if (!view.data) return;
  const speeds = Object.entries(view.data.speed);
  const top = Math.max(1, ...speeds.flatMap(([, s]) => s.um_s));
  g.fillStyle = "#333";
  g.font = "11px system-ui";
  g.fillText("speed", 4, 14);
  g.fillText(`${Math.round(top)} um/s`, 4, 28);
  for (const [arm, s] of speeds) {
    g.strokeStyle = ARM_COLOURS[arm];
    g.lineWidth = 1.2;
    g.beginPath();
    s.t_s.forEach((t, i) => {
      const x = xOf(canvas, t), y = canvas.height - 6 - (canvas.height - 16) * (s.um_s[i] / top);
      if (i) g.lineTo(x, y); else g.moveTo(x, y);
    });
    g.stroke();
  }
  cursor(g, canvas);
}

function cursor(g, canvas) {
  g.strokeStyle = "#000";
  g.lineWidth = 1;
  g.beginPath();
  g.moveTo(xOf(canvas, view.t), 0);
  g.lineTo(xOf(canvas, view.t), canvas.height);
  g.stroke();
}

function canvasX(canvas, event) {
  const box = canvas.getBoundingClientRect();
  return ((event.clientX - box.left) * canvas.width) / box.width;
}

// -- decisions -----------------------------------------------------------------------------------------------
async function decide(body, done) {
  if (!view.data || !list.selected) return;
  if (view.data.read_only) { say("this episode is being recorded: read-only until it is finished", true); return; }
  const [session, index] = list.selected;
  try {
    const row = await api(`/api/episodes/${session}/${index}/decision`, body);
    say(done(row));
    await refresh();
  } catch (err) {
    say(err.message, true);
  }
}

const trimOf = () => (view.data && view.data.trim) || [0, view.data.duration_s];
const actions = {
  accept: () => decide({ action: "accept" }, (r) => `${r.key}: accepted`),
  reject: () => {
    const reason = $("reason").value.trim();
    if (!reason) { $("reason").focus(); say("type why, then Enter"); return; }
    decide({ action: "reject", reason }, (r) => `${r.key}: rejected (${reason})`);
    $("reason").value = "";
    $("reason").blur();
  },
  trimIn: () => decide({ action: "trim", start_s: view.t, end_s: trimOf()[1] }, (r) => `${r.key}: kept ${fmt(r.trim) || "all"}`),
  trimOut: () => decide({ action: "trim", start_s: trimOf()[0], end_s: view.t }, (r) => `${r.key}: kept ${fmt(r.trim) || "all"}`),
  trimClear: () => decide({ action: "trim", start_s: 0, end_s: null }, (r) => `${r.key}: kept all`),
  switchAt: (t) => decide({ action: "switch", at_s: t }, (r) => `${r.key}: switch at ${fmt(r.switch_time_s)} s`),
  switchAuto: () => decide({ action: "switch", at_s: null }, (r) => `${r.key}: automatic switch (${fmt(r.switch_time_s)} s)`),
};

async function refresh() {
  await loadRows();
  if (list.selected) await select(list.selected[0], list.selected[1], true);
}

async function poll() {
  try {
    const { version, checked } = await api("/api/version");
    if (version !== list.version) await refresh();
    else if (checked !== list.checked) await loadRows();
  } catch (err) {
    say(`the review server does not answer (${err.message})`, true);
  }
  setTimeout(poll, 1000);
}

// -- wiring --------------------------------------------------------------------------------------------------
function wire() {
  $("filter").addEventListener("input", renderRows);
  $("flagged-only").addEventListener("change", renderRows);
  $("play").addEventListener("click", () => play());
  $("seek").addEventListener("input", (e) => { play(false); seek(Number(e.target.value)); });
  $("accept").addEventListener("click", actions.accept);
  $("reject").addEventListener("click", actions.reject);
  $("trim-in").addEventListener("click", actions.trimIn);
  $("trim-out").addEventListener("click", actions.trimOut);
  $("trim-clear").addEventListener("click", actions.trimClear);
  $("switch-here").addEventListener("click", () => actions.switchAt(view.t));
  $("switch-auto").addEventListener("click", actions.switchAuto);
  $("reason").addEventListener("keydown", (e) => {
    if (e.key === "Enter") actions.reject();
    if (e.key === "Escape") e.target.blur();
    e.stopPropagation();
  });
  $("filter").addEventListener("keydown", (e) => e.stopPropagation());
  for (const id of ["timeline", "speed"]) {
    const canvas = $(id);
    canvas.addEventListener("mousedown", (e) => {
      if (!view.data) return;
      const x = canvasX(canvas, e);
      const sw = switchTime();
      const y = ((e.clientY - canvas.getBoundingClientRect().top) * canvas.height) / canvas.getBoundingClientRect().height;
      if (id === "timeline" && sw !== null && sw !== undefined && Math.abs(x - xOf(canvas, sw)) < 8 && y < 44) {
        view.dragging = sw;
      } else {
        play(false);
        seek(tOf(canvas, x));
      }
    });
    canvas.addEventListener("mousemove", (e) => {
      if (!view.data || e.buttons !== 1) return;
      const t = Math.min(Math.max(tOf(canvas, canvasX(canvas, e)), 0), view.data.duration_s);
      if (view.dragging !== null) { view.dragging = t; drawTimeline(); } else seek(t);
    });
  }
  window.addEventListener("mouseup", () => {
    if (view.dragging === null) return;
    const t = view.dragging;
    view.dragging = null;
    actions.switchAt(t);
  });
  document.addEventListener("keydown", (e) => {
    if (e.ctrlKey || e.metaKey || e.altKey) return;
    const frameS = view.data && view.data.frame_s.length > 1 ? view.data.frame_s[1] - view.data.frame_s[0] : 1 / 30;
    const keys = {
      " ": () => play(),
      ArrowRight: () => { play(false); seek(view.t + (e.shiftKey ? 1 : frameS)); },
      ArrowLeft: () => { play(false); seek(view.t - (e.shiftKey ? 1 : frameS)); },
      j: () => step(1), k: () => step(-1),
      a: actions.accept, i: actions.trimIn, o: actions.trimOut, c: actions.trimClear,
      s: () => actions.switchAt(view.t), u: actions.switchAuto,
      r: () => { if ($("reason").value.trim()) actions.reject(); else { $("reason").focus(); say("type why, then Enter"); } },
    };
    const action = keys[e.key];
    if (action) { e.preventDefault(); action(); }
  });
}

async function main() {
  wire();
  try {
    const data = await loadRows();
    if (data.episodes.length) await select(data.episodes[0].session_id, data.episodes[0].index);
  } catch (err) {
    say(err.message, true);
  }
  setTimeout(poll, 1000);
}

main();
