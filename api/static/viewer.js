// semslam map viewer: plain JS + SVG, no dependencies (works offline).
// Draws /api/v1/graph?layout=true (positions computed server-side with networkx), shows a place's details from
// /api/v1/places/<id>, and edits label / note with the bearer token typed in the header.
"use strict";

const API = "/api/v1";
const SVGNS = "http://www.w3.org/2000/svg";
const VIEW = 1000; // layout [0, 1] is drawn in a VIEW x VIEW box
const $ = (id) => document.getElementById(id);

const state = { graph: null, nodes: new Map(), selected: null, view: { x: 0, y: 0, w: VIEW, h: VIEW } };

function token() { return $("token").value.trim(); }

async function api(path, options = {}) {
  const res = await fetch(API + path, options);
  const type = res.headers.get("content-type") || "";
  const body = type.includes("json") ? await res.json() : await res.text();
  if (!res.ok) {
    const msg = body && body.message ? body.message : `${res.status} ${res.statusText}`;
    const err = new Error(msg);
    err.status = res.status;
    throw err;
  }
  return body;
}

function showMessage(text) {
  const m = $("message");
  m.textContent = text;
  m.hidden = !text;
}

function fmtTime(t) {
  if (t === null || t === undefined) return "–";
  return new Date(t * 1000).toISOString().replace("T", " ").replace(/\.\d+Z$/, " UTC");
}

function el(name, attrs = {}, parent = null) {
  const e = document.createElementNS(SVGNS, name);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  if (parent) parent.appendChild(e);
  return e;
}

// maps larger than this are drawn from their most recently seen places (the downloads hold everything)
const MAX_DRAWN = 3000;

async function load() {
  showMessage("");
  const robot = $("robot").value.trim();
  const params = new URLSearchParams();
  if (robot) params.set("robot", robot);
  try {
    const info = await api("/info");
    state.info = info;
    let note = "";
    const listed = await api(`/places?limit=1&${params}`);
    if (listed.total > MAX_DRAWN) {
      const cut = await api(`/places?newest_first=true&limit=1&offset=${MAX_DRAWN - 1}&${params}`);
      if (cut.places.length) params.set("since", String(cut.places[0].last_seen));
      note = ` (the ${MAX_DRAWN} most recently seen of ${listed.total})`;
    }
    const q = params.toString();
    $("dl-graphml").href = `${API}/graph.graphml${robot ? "?robot=" + encodeURIComponent(robot) : ""}`;
    $("dl-json").href = `${API}/graph.json${robot ? "?robot=" + encodeURIComponent(robot) : ""}`;
    const graph = await api(`/graph?layout=true${q ? "&" + q : ""}`);
    $("stats").textContent = `${graph.nodes.length} places${note} · ${graph.edges.length} edges · ` +
      `${info.frames} frames` + (info.mutations_enabled ? "" : " · read-only (no api token configured)");
    render(graph);
    const wanted = new URLSearchParams(location.search).get("place");
    if (state.selected !== null && state.nodes.has(state.selected)) select(state.selected);
    else if (wanted && state.nodes.has(Number(wanted))) select(Number(wanted));
  } catch (e) {
    $("stats").textContent = "";
    showMessage(`could not load the map: ${e.message}`);
  }
}

function render(graph) {
  state.graph = graph;
  state.nodes.clear();
  const edgesG = $("edges"), nodesG = $("nodes");
  edgesG.replaceChildren();
  nodesG.replaceChildren();
  const n = graph.nodes.length;
  const base = Math.max(1.2, Math.min(14, 120 / Math.sqrt(Math.max(n, 1))));
  state.radius = base;
  $("graph").classList.toggle("dense", base < 5); // small nodes: no white ring hiding the edges
  const pos = new Map();
  for (const node of graph.nodes) {
    pos.set(node.id, [(node.x ?? 0.5) * VIEW, (node.y ?? 0.5) * VIEW]);
  }
  for (const e of graph.edges) {
    const a = pos.get(e.source), b = pos.get(e.target);
    if (!a || !b) continue;
    const line = el("line", { x1: a[0], y1: a[1], x2: b[0], y2: b[1], class: `edge ${e.kind}` }, edgesG);
    line.dataset.source = e.source;
    line.dataset.target = e.target;
    const t = el("title", {}, line);
    t.textContent = `${e.kind} ${e.source}–${e.target}` + (e.score !== null && e.score !== undefined ?
      ` (score ${Number(e.score).toFixed(2)})` : "");
  }
  for (const node of graph.nodes) {
    const [x, y] = pos.get(node.id);
    const g = el("g", { class: "node" + (node.label ? " labelled" : ""), transform: `translate(${x},${y})` }, nodesG);
    g.dataset.id = node.id;
    const r = base * (1 + 0.25 * Math.log2(Math.max(1, node.visit_count || 1)));
    el("circle", { r: r.toFixed(2) }, g);
    const text = el("text", { x: (r + 3).toFixed(1), y: (base * 0.55).toFixed(1) }, g);
    text.style.fontSize = `${(base * 1.6).toFixed(1)}px`;
    text.textContent = node.label || (n <= 300 ? String(node.id) : "");
    g.addEventListener("click", (ev) => { ev.stopPropagation(); select(node.id); });
    g.addEventListener("mouseenter", (ev) => showTooltip(node, ev));
    g.addEventListener("mousemove", (ev) => moveTooltip(ev));
    g.addEventListener("mouseleave", hideTooltip);
    state.nodes.set(node.id, { node, g });
  }
  state.home = fitView(pos, base);
  setView(state.home);
}

// the initial view: the nodes' bounding box with a margin, at the canvas' aspect ratio
function fitView(pos, base) {
  if (!pos.size) return { x: 0, y: 0, w: VIEW, h: VIEW };
  let x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
  for (const [x, y] of pos.values()) {
    x0 = Math.min(x0, x); y0 = Math.min(y0, y); x1 = Math.max(x1, x); y1 = Math.max(y1, y);
  }
  const pad = 6 * base + 20;
  let w = Math.max(x1 - x0, 50) + 2 * pad, h = Math.max(y1 - y0, 50) + 2 * pad;
  const box = $("graph").getBoundingClientRect();
  const aspect = box.width > 0 && box.height > 0 ? box.width / box.height : 1;
  const cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
  if (w / h < aspect) w = h * aspect; else h = w / aspect;
  return { x: cx - w / 2, y: cy - h / 2, w, h };
}

// ---------------------------------------------------------------- tooltip (thumbnail on hover)
function showTooltip(node, ev) {
  const tip = $("tooltip");
  $("tooltip-img").src = `${API}/places/${node.id}/thumbnail.png`;
  $("tooltip-text").textContent = `place ${node.id}` + (node.label ? ` · ${node.label}` : "") +
    ` · ${node.visit_count || 1} visit(s)`;
  tip.hidden = false;
  moveTooltip(ev);
}
function moveTooltip(ev) {
  const box = $("canvas").getBoundingClientRect();
  const tip = $("tooltip");
  let x = ev.clientX - box.left + 14, y = ev.clientY - box.top + 14;
  if (x + 180 > box.width) x -= 200;
  if (y + 160 > box.height) y -= 180;
  tip.style.left = `${x}px`;
  tip.style.top = `${y}px`;
}
function hideTooltip() { $("tooltip").hidden = true; }

// ---------------------------------------------------------------- details panel
async function select(id) {
  state.selected = id;
  for (const { g } of state.nodes.values()) g.classList.remove("selected", "neighbour");
  const entry = state.nodes.get(id);
  if (entry) entry.g.classList.add("selected");
  let p;
  try {
    p = await api(`/places/${id}`);
  } catch (e) {
    showMessage(`place ${id}: ${e.message}`);
    return;
  }
  if (state.selected !== id) return; // a newer click won
  for (const nb of p.neighbours) {
    const ne = state.nodes.get(nb.place_id);
    if (ne) ne.g.classList.add("neighbour");
  }
  $("hint").hidden = true;
  $("place").hidden = false;
  $("detail-title").textContent = `Place ${p.id}` + (p.label ? ` — ${p.label}` : "");
  $("detail-thumb").closest("figure").hidden = !p.has_thumbnail;
  if (p.has_thumbnail) $("detail-thumb").src = `${API}/places/${p.id}/thumbnail.png`;
  $("detail-recon").src = `${API}/places/${p.id}/reconstruction.png`;
  const rows = [
    ["label", p.label || "–"], ["note", p.note || "–"], ["visits", p.visits], ["frames", p.frames],
    ["first seen", fmtTime(p.first_seen)], ["last seen", fmtTime(p.last_seen)],
    ["robots", p.robots.join(", ") || "–"], ["reference frame", p.reference_frame_id ?? "–"],
  ];
  const table = $("detail-table");
  table.replaceChildren();
  for (const [k, v] of rows) {
    const tr = table.insertRow();
    tr.insertCell().textContent = k;
    tr.insertCell().textContent = String(v);
    tr.dataset.field = k;
  }
  const ul = $("detail-neighbours");
  ul.replaceChildren();
  for (const nb of p.neighbours) {
    const li = document.createElement("li");
    const a = document.createElement("a");
    a.textContent = `place ${nb.place_id}`;
    a.addEventListener("click", () => select(nb.place_id));
    li.appendChild(a);
    li.appendChild(document.createTextNode(` · ${nb.kind}` +
      (nb.score !== null && nb.score !== undefined ? ` (${Number(nb.score).toFixed(2)})` : "") +
      (nb.note ? ` · ${nb.note}` : "")));
    ul.appendChild(li);
  }
  if (!p.neighbours.length) ul.innerHTML = "<li>none</li>";
  $("edit-label").value = p.label || "";
  $("edit-note").value = p.note || "";
  $("edit-status").textContent = "";
  updateEditable();
}

function updateEditable() {
  const enabled = token() !== "" && (!state.info || state.info.mutations_enabled);
  for (const id of ["edit-label", "edit-note", "edit-save"]) $(id).disabled = !enabled;
  const status = $("edit-status");
  if (!enabled && !status.classList.contains("error")) {
    status.textContent = state.info && !state.info.mutations_enabled ?
      "editing is off: the server has no api token configured" : "enter the token above to edit";
  } else if (enabled && status.textContent.startsWith("enter the token")) {
    status.textContent = "";
  }
}

async function saveEdits(ev) {
  ev.preventDefault();
  const id = state.selected;
  if (id === null) return;
  const status = $("edit-status");
  status.classList.remove("error");
  status.textContent = "saving…";
  const headers = { "Content-Type": "application/json", "Authorization": `Bearer ${token()}` };
  try {
    await api(`/places/${id}/label`, { method: "PUT", headers,
      body: JSON.stringify({ label: $("edit-label").value }) });
    await api(`/places/${id}/note`, { method: "PUT", headers,
      body: JSON.stringify({ note: $("edit-note").value }) });
    status.textContent = "saved";
    const entry = state.nodes.get(id);
    if (entry) {
      const label = $("edit-label").value.trim();
      entry.node.label = label || null;
      entry.g.classList.toggle("labelled", !!label);
      entry.g.querySelector("text").textContent = label || (state.nodes.size <= 300 ? String(id) : "");
    }
    await select(id);
    status.textContent = "saved";
  } catch (e) {
    status.classList.add("error");
    status.textContent = e.message;
  }
}

// ---------------------------------------------------------------- pan / zoom (viewBox)
function setView(v) {
  state.view = v;
  $("graph").setAttribute("viewBox", `${v.x} ${v.y} ${v.w} ${v.h}`);
}

function svgPoint(ev) {
  const svg = $("graph");
  const pt = svg.createSVGPoint();
  pt.x = ev.clientX; pt.y = ev.clientY;
  return pt.matrixTransform(svg.getScreenCTM().inverse());
}

function setupPanZoom() {
  const svg = $("graph");
  svg.addEventListener("wheel", (ev) => {
    ev.preventDefault();
    const p = svgPoint(ev);
    const f = ev.deltaY > 0 ? 1.15 : 1 / 1.15;
    const v = state.view;
    setView({ x: p.x - (p.x - v.x) * f, y: p.y - (p.y - v.y) * f, w: v.w * f, h: v.h * f });
  }, { passive: false });
  let drag = null;
  svg.addEventListener("mousedown", (ev) => {
    if (ev.target.closest(".node")) return;
    drag = { p: svgPoint(ev), v: { ...state.view } };
    svg.classList.add("dragging");
  });
  window.addEventListener("mousemove", (ev) => {
    if (!drag) return;
    const p = svgPoint(ev);
    const v = state.view;
    setView({ x: v.x - (p.x - drag.p.x), y: v.y - (p.y - drag.p.y), w: v.w, h: v.h });
  });
  window.addEventListener("mouseup", () => { drag = null; svg.classList.remove("dragging"); });
  svg.addEventListener("dblclick", () => setView(state.home || { x: 0, y: 0, w: VIEW, h: VIEW }));
}

function init() {
  const saved = sessionStorage.getItem("semslam-token");
  if (saved) $("token").value = saved;
  $("token").addEventListener("input", () => {
    sessionStorage.setItem("semslam-token", token());
    $("edit-status").classList.remove("error");
    updateEditable();
  });
  $("reload").addEventListener("click", load);
  $("robot").addEventListener("change", load);
  $("edit").addEventListener("submit", saveEdits);
  for (const id of ["detail-thumb", "detail-recon"]) {  // a place without an image: hide its figure
    $(id).addEventListener("error", (ev) => { ev.target.closest("figure").hidden = true; });
    $(id).addEventListener("load", (ev) => { ev.target.closest("figure").hidden = false; });
  }
  setupPanZoom();
  load();
}

init();
