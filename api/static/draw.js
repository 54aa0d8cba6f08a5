// semslam viewer: drawing the place graph (nodes, parallel edges, labels, the legend, a robot's track) and the
// view (fit to the visible area, pan, zoom).
"use strict";

import { $, EDGE_KINDS, VIEW, el, robotColour, searchFields, state } from "./common.js";

// ---------------------------------------------------------------- the graph
export function render(graph, handlers) {
  state.graph = graph;
  state.nodes.clear();
  const edgesG = $("edges"), nodesG = $("nodes");
  edgesG.replaceChildren();
  nodesG.replaceChildren();
  $("track-layer").replaceChildren();
  const n = graph.nodes.length;
  // the layout keeps nodes at least min_distance apart: circles stay below half of it, so none overlap
  const spacing = (graph.graph.layout && graph.graph.layout.min_distance ? graph.graph.layout.min_distance : 0.05) * VIEW;
  const base = Math.max(0.6, Math.min(14, 120 / Math.sqrt(Math.max(n, 1)), spacing * 0.3));
  const rMax = spacing * 0.45;
  state.radius = base;
  state.spacing = spacing;
  $("graph").classList.toggle("dense", base < 5);
  const pos = new Map();
  for (const node of graph.nodes) pos.set(node.id, [(node.x ?? 0.5) * VIEW, (node.y ?? 0.5) * VIEW]);
  state.pos = pos;
  drawEdges(graph.edges, pos, edgesG, spacing);
  const labels = n <= 300;
  for (const node of graph.nodes) {
    const [x, y] = pos.get(node.id);
    const robots = [...(node.robots || [])].sort();
    const cls = ["node", node.label ? "labelled" : "", robots.length > 1 ? "multi" : ""].filter(Boolean).join(" ");
    const g = el("g", { class: cls, transform: `translate(${x.toFixed(2)},${y.toFixed(2)})` }, nodesG);
    g.dataset.id = node.id;
    const r = Math.min(rMax, base * (1 + 0.25 * Math.log2(Math.max(1, node.visit_count || 1))));
    if (robots.length > 1) el("circle", { r: (r * 1.0).toFixed(2), class: "ring" }, g);
    const c = el("circle", { r: (robots.length > 1 ? r * 0.7 : r).toFixed(2), class: "dot" }, g);
    c.style.fill = robots.length ? robotColour(robots[0]) : "#888";
    if (node.label || labels) {
      const text = el("text", { x: (r + 2).toFixed(1), y: (Math.min(base, spacing * 0.3) * 0.5).toFixed(1) }, g);
      text.style.fontSize = `${Math.max(4, Math.min(base * 1.6, spacing * 0.45)).toFixed(1)}px`;
      text.textContent = node.label || String(node.id);
    }
    g.addEventListener("click", (ev) => { ev.stopPropagation(); handlers.select(node.id); });
    g.addEventListener("mouseenter", (ev) => handlers.hover(node, ev));
    g.addEventListener("mousemove", (ev) => handlers.move(ev));
    g.addEventListener("mouseleave", handlers.leave);
    state.nodes.set(node.id, { node, g, r });
  }
  declutterLabels();
  renderLegend();
  applyFilters();
}

// edges between the same two places (of different kinds) are drawn as curves bowed apart, not on top of each other
function drawEdges(edges, pos, parent, spacing) {
  const groups = new Map();
  for (const e of edges) {
    if (e.source === e.target || !pos.has(e.source) || !pos.has(e.target)) continue;
    const key = e.source < e.target ? `${e.source}-${e.target}` : `${e.target}-${e.source}`;
    if (!groups.has(key)) groups.set(key, []);
    groups.get(key).push(e);
  }
  const gap = Math.max(2, Math.min(spacing * 0.35, 12));
  for (const group of groups.values()) {
    group.sort((a, b) => EDGE_KINDS.indexOf(a.kind) - EDGE_KINDS.indexOf(b.kind) || a.id - b.id);
    group.forEach((e, i) => {
      const lo = Math.min(e.source, e.target), hi = Math.max(e.source, e.target);
      const [x1, y1] = pos.get(lo), [x2, y2] = pos.get(hi);
      const off = (i - (group.length - 1) / 2) * gap;
      let d = `M${x1.toFixed(2)},${y1.toFixed(2)} L${x2.toFixed(2)},${y2.toFixed(2)}`;
      if (off !== 0) {
        const len = Math.hypot(x2 - x1, y2 - y1) || 1;
        const cx = (x1 + x2) / 2 - ((y2 - y1) / len) * off * 2, cy = (y1 + y2) / 2 + ((x2 - x1) / len) * off * 2;
        d = `M${x1.toFixed(2)},${y1.toFixed(2)} Q${cx.toFixed(2)},${cy.toFixed(2)} ${x2.toFixed(2)},${y2.toFixed(2)}`;
      }
      const path = el("path", { d, class: `edge ${e.kind}`, fill: "none" }, parent);
      path.dataset.source = e.source;
      path.dataset.target = e.target;
      path.dataset.offset = off.toFixed(2);
      el("title", {}, path).textContent = `${e.kind} ${e.source}–${e.target}` +
        (e.score !== null && e.score !== undefined ? ` (score ${Number(e.score).toFixed(2)})` : "");
    });
  }
}

// labels that would cover another label are hidden (labelled places and busy places first); hover shows all
function declutterLabels() {
  const entries = [...state.nodes.values()].filter((e) => e.g.querySelector("text"));
  entries.sort((a, b) => (!!b.node.label - !!a.node.label) || ((b.node.visit_count || 1) - (a.node.visit_count || 1)));
  const placed = [];
  for (const e of entries) {
    const t = e.g.querySelector("text");
    const [x, y] = state.pos.get(e.node.id);
    const bb = t.getBBox();
    const box = { x0: x + bb.x, y0: y + bb.y, x1: x + bb.x + bb.width, y1: y + bb.y + bb.height };
    const hit = placed.some((p) => box.x0 < p.x1 && p.x0 < box.x1 && box.y0 < p.y1 && p.y0 < box.y1);
    t.classList.toggle("hidden-label", hit);
    if (!hit) placed.push(box);
  }
}

// ---------------------------------------------------------------- filters: robot time range, search
export function applyFilters() {
  const range = state.range, q = state.query.trim().toLowerCase();
  let shown = 0, matches = 0;
  const visible = new Set();
  for (const { node, g } of state.nodes.values()) {
    const inRange = !range || ((node.last_seen ?? Infinity) >= range[0] && (node.first_seen ?? -Infinity) <= range[1]);
    g.classList.toggle("filtered", !inRange);
    if (inRange) { visible.add(node.id); shown++; }
    const match = q !== "" && inRange && searchFields.some((f) => (f(node) || "").toLowerCase().includes(q));
    g.classList.toggle("match", match);
    g.classList.toggle("dimmed", q !== "" && !match);
    if (match) matches++;
  }
  for (const p of $("edges").children) {
    p.classList.toggle("filtered", !(visible.has(Number(p.dataset.source)) && visible.has(Number(p.dataset.target))));
  }
  state.visible = visible;
  drawTrack();
  return { shown, matches };
}

// ---------------------------------------------------------------- a robot's track (its places over time)
export function drawTrack() {
  const layer = $("track-layer");
  layer.replaceChildren();
  const t = state.track;
  if (!t || !state.pos) return;
  const range = state.range;
  const pts = t.steps.filter((s) => state.pos.has(s.place_id) &&
    (!range || (s.last_seen >= range[0] && s.first_seen <= range[1]))).map((s) => state.pos.get(s.place_id));
  if (pts.length < 1) return;
  const colour = robotColour(t.robot_id);
  const line = el("polyline", { points: pts.map(([x, y]) => `${x.toFixed(2)},${y.toFixed(2)}`).join(" "),
    class: "track" }, layer);
  line.style.stroke = colour;
  line.dataset.robot = t.robot_id;
  line.dataset.steps = String(pts.length);
  // the direction of travel: an arrowhead at the middle of each move (at most 400 of them)
  const size = Math.max(2.5, Math.min(state.spacing * 0.3, 9));
  const every = Math.max(1, Math.ceil((pts.length - 1) / 400));
  for (let i = 1; i < pts.length; i += every) {
    const [x1, y1] = pts[i - 1], [x2, y2] = pts[i];
    const len = Math.hypot(x2 - x1, y2 - y1);
    if (len < size) continue;
    const ux = (x2 - x1) / len, uy = (y2 - y1) / len, mx = (x1 + x2) / 2, my = (y1 + y2) / 2;
    const p = [[mx + ux * size, my + uy * size], [mx - uy * size * 0.6, my + ux * size * 0.6],
      [mx + uy * size * 0.6, my - ux * size * 0.6]];
    el("polygon", { points: p.map(([a, b]) => `${a.toFixed(2)},${b.toFixed(2)}`).join(" "), class: "track-arrow" },
      layer).style.fill = colour;
  }
  el("circle", { cx: pts[0][0], cy: pts[0][1], r: Math.max(2, Math.min(state.spacing * 0.45, state.radius * 1.4)),
    class: "track-start" }, layer).style.fill = colour;
}

// ---------------------------------------------------------------- the legend: every colour and shape drawn
export function renderLegend() {
  const lg = $("legend");
  lg.replaceChildren();
  const add = (html, cls = "") => {
    const s = document.createElement("span");
    if (cls) s.className = cls;
    s.innerHTML = html;
    lg.appendChild(s);
    return s;
  };
  const drawnRobots = new Set();
  for (const { node } of state.nodes.values()) for (const r of node.robots || []) drawnRobots.add(r);
  for (const r of state.robots.filter((x) => drawnRobots.has(x))) {
    add(`<i class="dot-sw" style="background:${robotColour(r)}"></i>robot ${r}`, "robot").dataset.robot = r;
  }
  add('<i class="dot-sw multi-sw"></i>seen by several robots');
  add('<i class="dot-sw labelled-sw"></i>labelled place');
  add('<i class="dot-sw small-sw"></i><i class="dot-sw big-sw"></i>size: visits');
  add('<i class="dot-sw selected-sw"></i>selected / <i class="dot-sw neighbour-sw"></i>neighbours');
  for (const k of EDGE_KINDS) add(`<i class="sw ${k}"></i>${k}`, "edge-kind").dataset.kind = k;
  if (state.track) add(`<i class="sw track-sw" style="border-color:${robotColour(state.track.robot_id)}"></i>` +
    `track of ${state.track.robot_id} (arrows: direction, disc: start)`, "track-entry");
  if (state.query.trim()) add('<i class="dot-sw match-sw"></i>search match');
}

// ---------------------------------------------------------------- the view: fit, pan, zoom (viewBox)
export function fitView() {
  const ids = state.visible && state.visible.size ? [...state.visible] : [...state.nodes.keys()];
  if (!ids.length) return setView({ x: 0, y: 0, w: VIEW, h: VIEW });
  let x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
  for (const id of ids) {
    const [x, y] = state.pos.get(id);
    x0 = Math.min(x0, x); y0 = Math.min(y0, y); x1 = Math.max(x1, x); y1 = Math.max(y1, y);
  }
  const box = $("graph").getBoundingClientRect();
  const pad = Math.max(state.spacing || 20, 3 * state.radius + 10);
  // room on the right for the labels (about 8 characters)
  const labelRoom = state.nodes.size <= 300 ? Math.min(state.spacing * 0.45, state.radius * 1.6) * 5 : 0;
  let w = Math.max(x1 - x0, 50) + 2 * pad + labelRoom, h = Math.max(y1 - y0, 50) + 2 * pad;
  const aspect = box.width > 0 && box.height > 0 ? box.width / box.height : 1;
  const cx = (x0 + x1 + labelRoom) / 2, cy = (y0 + y1) / 2;
  if (w / h < aspect) w = h * aspect; else h = w / aspect;
  state.home = { x: cx - w / 2, y: cy - h / 2, w, h };
  setView(state.home);
}

export function setView(v) {
  state.view = v;
  $("graph").setAttribute("viewBox", `${v.x} ${v.y} ${v.w} ${v.h}`);
}

export function centreOn(id) {
  const p = state.pos && state.pos.get(id);
  if (!p) return;
  const v = state.view;
  setView({ x: p[0] - v.w / 2, y: p[1] - v.h / 2, w: v.w, h: v.h });
}

function svgPoint(ev) {
  const svg = $("graph");
  const pt = svg.createSVGPoint();
  pt.x = ev.clientX; pt.y = ev.clientY;
  return pt.matrixTransform(svg.getScreenCTM().inverse());
}

export function setupPanZoom() {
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
    drag = { p: svgPoint(ev) };
    svg.classList.add("dragging");
  });
  window.addEventListener("mousemove", (ev) => {
    if (!drag) return;
    const p = svgPoint(ev);
    const v = state.view;
    setView({ x: v.x - (p.x - drag.p.x), y: v.y - (p.y - drag.p.y), w: v.w, h: v.h });
  });
  window.addEventListener("mouseup", () => { drag = null; svg.classList.remove("dragging"); });
  svg.addEventListener("dblclick", () => fitView());
  window.addEventListener("resize", () => fitView());
}
