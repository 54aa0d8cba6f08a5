// semslam map viewer: plain JS modules + SVG, no dependencies (works offline).
// Draws /api/v1/graph?layout=true (positions computed server-side, api/layout.py: no two places closer than
// graph.layout.min_distance), a robot selector (/api/v1/robots), a robot's track on demand
// (/api/v1/robots/<id>/track), a time range, search by label / note / place words (words.js), and the place panel
// (panel.js).
"use strict";

import { $, API, api, robotColour, showMessage, state } from "./common.js";
import { applyFilters, centreOn, drawTrack, fitView, render, renderLegend, setupPanZoom } from "./draw.js";
import { hideTooltip, moveTooltip, saveEdits, select, showTooltip, updateEditable } from "./panel.js";
import { bestWordMatch } from "./words.js";

// maps larger than this are drawn from their most recently seen places (the downloads hold everything)
const MAX_DRAWN = 3000;
const SLIDER_STEPS = 1000;

const handlers = { select, hover: showTooltip, move: moveTooltip, leave: hideTooltip };

function robot() { return $("robot").value; }

async function loadRobots() {
  const list = await api("/robots");
  state.robots = list.robots.map((r) => r.id).sort();
  const sel = $("robot");
  const wanted = sel.value || new URLSearchParams(location.search).get("robot") || "";
  sel.replaceChildren();
  const all = document.createElement("option");
  all.value = "";
  all.textContent = `all robots (${state.robots.length})`;
  sel.appendChild(all);
  for (const r of list.robots.slice().sort((a, b) => (a.id < b.id ? -1 : 1))) {
    const o = document.createElement("option");
    o.value = r.id;
    o.textContent = `${r.id} · ${r.places} place(s)`;
    o.style.color = robotColour(r.id);
    sel.appendChild(o);
  }
  sel.value = state.robots.includes(wanted) ? wanted : "";
}

async function load() {
  showMessage("");
  try {
    state.info = await api("/info");
    await loadRobots();
    const params = new URLSearchParams();
    if (robot()) params.set("robot", robot());
    let note = "";
    const listed = await api(`/places?limit=1&${params}`);
    if (listed.total > MAX_DRAWN) {
      const cut = await api(`/places?newest_first=true&limit=1&offset=${MAX_DRAWN - 1}&${params}`);
      if (cut.places.length) params.set("since", String(cut.places[0].last_seen));
      note = ` (the ${MAX_DRAWN} most recently seen of ${listed.total})`;
    }
    const q = params.toString();
    const filter = robot() ? "?robot=" + encodeURIComponent(robot()) : "";
    $("dl-graphml").href = `${API}/graph.graphml${filter}`;
    $("dl-json").href = `${API}/graph.json${filter}`;
    const graph = await api(`/graph?layout=true${q ? "&" + q : ""}`);
    state.note = note;
    render(graph, handlers);
    setupTimeRange(graph);
    state.track = null;
    $("track").checked = false;
    $("track").disabled = !robot();
    updateStats();
    fitView();
    const wanted = new URLSearchParams(location.search).get("place");
    if (state.selected !== null && state.nodes.has(state.selected)) select(state.selected);
    else if (wanted && state.nodes.has(Number(wanted))) select(Number(wanted));
  } catch (e) {
    $("stats").textContent = "";
    showMessage(`could not load the map: ${e.message}`);
  }
}

function updateStats() {
  const g = state.graph;
  const shown = state.visible ? state.visible.size : g.nodes.length;
  const part = shown < g.nodes.length ? `${shown} of ${g.nodes.length}` : `${g.nodes.length}`;
  $("stats").textContent = `${part} places${state.note || ""} · ${g.edges.length} edges · ${state.info.frames} frames` +
    (state.info.mutations_enabled ? "" : " · read-only (no api token configured)");
}

// ---------------------------------------------------------------- time range (places seen between t0 and t1)
function setupTimeRange(graph) {
  let lo = Infinity, hi = -Infinity;
  for (const n of graph.nodes) {
    if (n.first_seen !== null && n.first_seen !== undefined) lo = Math.min(lo, n.first_seen);
    if (n.last_seen !== null && n.last_seen !== undefined) hi = Math.max(hi, n.last_seen);
  }
  const ok = Number.isFinite(lo) && Number.isFinite(hi) && hi > lo;
  state.bounds = ok ? [lo, hi] : null;
  for (const id of ["t0", "t1"]) $(id).disabled = !ok;
  $("t0").value = "0";
  $("t1").value = String(SLIDER_STEPS);
  state.range = null;
  showRange();
}

function sliderTime(id) {
  const [lo, hi] = state.bounds;
  return lo + (hi - lo) * Number($(id).value) / SLIDER_STEPS;
}

function onRange(ev) {
  if (!state.bounds) return;
  let a = Number($("t0").value), b = Number($("t1").value);
  if (a > b) { if (ev.target.id === "t0") b = a; else a = b; $("t0").value = String(a); $("t1").value = String(b); }
  state.range = a === 0 && b === SLIDER_STEPS ? null : [sliderTime("t0"), sliderTime("t1")];
  showRange();
  applyFilters();
  updateStats();
}

function showRange() {
  const fmt = (t) => new Date(t * 1000).toISOString().slice(0, 19).replace("T", " ");
  $("range-text").textContent = state.bounds ?
    `${fmt(state.range ? state.range[0] : state.bounds[0])} – ${fmt(state.range ? state.range[1] : state.bounds[1])} UTC` :
    "no time range";
}

// ---------------------------------------------------------------- search by label / note / place words
function onSearch() {
  state.query = $("search").value;
  const { matches } = applyFilters();
  $("search-count").textContent = state.query.trim() ? `${matches} match${matches === 1 ? "" : "es"}` : "";
  renderLegend();
}

async function onSearchKey(ev) {
  if (ev.key !== "Enter") return;
  const best = await bestWordMatch(state.query);  // a place word: its best-scoring place, else the first match
  const first = best !== null && state.nodes.has(best) ? state.nodes.get(best) :
    [...state.nodes.values()].find((e) => e.g.classList.contains("match"));
  if (first) { select(first.node.id); centreOn(first.node.id); }
}

// ---------------------------------------------------------------- a robot's track
async function onTrack() {
  if (!$("track").checked || !robot()) {
    state.track = null;
  } else {
    try {
      state.track = await api(`/robots/${encodeURIComponent(robot())}/track`);
    } catch (e) {
      showMessage(`track of ${robot()}: ${e.message}`);
      state.track = null;
    }
  }
  drawTrack();
  renderLegend();
}

function init() {
  const saved = sessionStorage.getItem("semslam-token");
  if (saved) $("token").value = saved;
  $("token").addEventListener("input", () => {
    sessionStorage.setItem("semslam-token", $("token").value.trim());
    $("edit-status").classList.remove("error");
    updateEditable();
  });
  $("reload").addEventListener("click", load);
  $("robot").addEventListener("change", load);
  $("track").addEventListener("change", onTrack);
  $("t0").addEventListener("input", onRange);
  $("t1").addEventListener("input", onRange);
  $("search").addEventListener("input", onSearch);
  $("search").addEventListener("keydown", onSearchKey);
  $("edit").addEventListener("submit", (ev) => saveEdits(ev, (entry) => {
    entry.g.classList.toggle("labelled", !!entry.node.label);
    const t = entry.g.querySelector("text");
    if (t) t.textContent = entry.node.label || String(entry.node.id);
    renderLegend();
  }));
  for (const id of ["detail-thumb", "detail-recon"]) {  // a place without an image: hide its figure
    $(id).addEventListener("error", (ev) => { ev.target.closest("figure").hidden = true; });
    $(id).addEventListener("load", (ev) => { ev.target.closest("figure").hidden = false; });
  }
  setupPanZoom();
  load();
}

init();
