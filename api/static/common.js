// semslam viewer: what every part shares (API access, DOM helpers, the colours, the one state object).
"use strict";

export const API = "/api/v1";
export const SVGNS = "http://www.w3.org/2000/svg";
export const VIEW = 1000; // the layout's [0, 1] is drawn in a VIEW x VIEW box
export const $ = (id) => document.getElementById(id);

// one colour per robot, by the robot's index in the sorted robot list (api/foxglove_scene.py ROBOT_COLOURS)
export const ROBOT_COLOURS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf",
  "#bcbd22", "#ff7f0e", "#393b79", "#637939", "#843c39", "#7b4173", "#3182bd", "#e6550d", "#31a354"];
export const EDGE_KINDS = ["traversal", "revisit", "operator"];

export const state = {
  graph: null, nodes: new Map(), selected: null, robots: [], view: { x: 0, y: 0, w: VIEW, h: VIEW },
  range: null, query: "", track: null,
};

export function robotColour(robot) {
  const i = state.robots.indexOf(robot);
  return ROBOT_COLOURS[(i < 0 ? state.robots.length : i) % ROBOT_COLOURS.length];
}

export function token() { return $("token").value.trim(); }

export async function api(path, options = {}) {
  const res = await fetch(API + path, options);
  const type = res.headers.get("content-type") || "";
  const body = type.includes("json") ? await res.json() : await res.text();
  if (!res.ok) {
    const err = new Error(body && body.message ? body.message : `${res.status} ${res.statusText}`);
    err.status = res.status;
    throw err;
  }
  return body;
}

export function showMessage(text) {
  const m = $("message");
  m.textContent = text;
  m.hidden = !text;
}

export function fmtTime(t) {
  if (t === null || t === undefined) return "–";
  return new Date(t * 1000).toISOString().replace("T", " ").replace(/\.\d+Z$/, " UTC");
}

export function el(name, attrs = {}, parent = null) {
  const e = document.createElementNS(SVGNS, name);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  if (parent) parent.appendChild(e);
  return e;
}

// the text a place is found by (search box); more fields can be added here
export const searchFields = [(node) => node.label, (node) => node.note, (node) => (node.words || []).join(" · "),
  (node) => node.description];
