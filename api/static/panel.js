// semslam viewer: the place panel (details, the place's frames as thumbnails, operator edits) and the tooltip.
"use strict";

import { $, API, api, fmtTime, state, token } from "./common.js";
import { enableWordEdits, renderWords } from "./words.js";

const FRAMES_PAGE = 24;

// ---------------------------------------------------------------- tooltip (thumbnail on hover)
export function showTooltip(node, ev) {
  $("tooltip-img").src = `${API}/places/${node.id}/thumbnail.png`;
  $("tooltip-text").textContent = `place ${node.id}` + (node.label ? ` · ${node.label}` : "") +
    ` · ${node.visit_count || 1} visit(s)` + ((node.robots || []).length ? ` · ${[...node.robots].sort().join(", ")}` : "");
  $("tooltip").hidden = false;
  moveTooltip(ev);
}

export function moveTooltip(ev) {
  const box = $("canvas").getBoundingClientRect();
  const tip = $("tooltip");
  let x = ev.clientX - box.left + 14, y = ev.clientY - box.top + 14;
  if (x + 180 > box.width) x -= 200;
  if (y + 160 > box.height) y -= 180;
  tip.style.left = `${x}px`;
  tip.style.top = `${y}px`;
}

export function hideTooltip() { $("tooltip").hidden = true; }

// ---------------------------------------------------------------- details
export async function select(id) {
  state.selected = id;
  for (const { g } of state.nodes.values()) g.classList.remove("selected", "neighbour");
  const entry = state.nodes.get(id);
  if (entry) entry.g.classList.add("selected");
  let p;
  try {
    p = await api(`/places/${id}`);
  } catch (e) {
    $("message").textContent = `place ${id}: ${e.message}`;
    $("message").hidden = false;
    return;
  }
  if (state.selected !== id) return; // a newer click won
  for (const nb of p.neighbours) {
    const ne = state.nodes.get(nb.place_id);
    if (ne) ne.g.classList.add("neighbour");
  }
  $("hint").hidden = true;
  $("place").hidden = false;
  $("place").dataset.id = String(p.id);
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
  renderWords(p, select);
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
  $("detail-frames").replaceChildren();
  await loadFrames(p.id, 0);
  $("edit-label").value = p.label || "";
  $("edit-note").value = p.note || "";
  $("edit-status").textContent = "";
  updateEditable();
}

// the place's stored frames, oldest first, as thumbnails (a page at a time)
async function loadFrames(placeId, offset) {
  let page;
  try {
    page = await api(`/places/${placeId}/frames?limit=${FRAMES_PAGE}&offset=${offset}`);
  } catch (e) {
    $("frames-count").textContent = `frames: ${e.message}`;
    return;
  }
  if (state.selected !== placeId) return;
  const grid = $("detail-frames");
  for (const f of page.frames) {
    const img = document.createElement("img");
    img.loading = "lazy";
    img.alt = `frame ${f.id}`;
    img.dataset.frame = String(f.id);
    img.className = `frame-thumb ${f.kind}`;
    img.title = `frame ${f.id} · ${f.robot_id} #${f.seq} · ${fmtTime(f.stamp)} · ${f.kind}` +
      (f.similarity !== null && f.similarity !== undefined ? ` · similarity ${Number(f.similarity).toFixed(2)}` : "");
    img.src = `${API}/frames/${f.id}/thumbnail`;
    img.addEventListener("error", () => img.classList.add("missing"));
    grid.appendChild(img);
  }
  const shown = grid.children.length;
  $("frames-count").textContent = `${shown} of ${page.total} frame(s)`;
  const more = $("frames-more");
  more.hidden = shown >= page.total;
  more.onclick = () => loadFrames(placeId, shown);
}

// ---------------------------------------------------------------- operator edits (bearer token)
export function updateEditable() {
  const enabled = token() !== "" && (!state.info || state.info.mutations_enabled);
  for (const id of ["edit-label", "edit-note", "edit-save"]) $(id).disabled = !enabled;
  enableWordEdits(enabled);
  const status = $("edit-status");
  if (!enabled && !status.classList.contains("error")) {
    status.textContent = state.info && !state.info.mutations_enabled ?
      "editing is off: the server has no api token configured" : "enter the token above to edit";
  } else if (enabled && status.textContent.startsWith("enter the token")) {
    status.textContent = "";
  }
}

export async function saveEdits(ev, onSaved) {
  ev.preventDefault();
  const id = state.selected;
  if (id === null) return;
  const status = $("edit-status");
  status.classList.remove("error");
  status.textContent = "saving…";
  const headers = { "Content-Type": "application/json", "Authorization": `Bearer ${token()}` };
  try {
    await api(`/places/${id}/label`, { method: "PUT", headers, body: JSON.stringify({ label: $("edit-label").value }) });
    await api(`/places/${id}/note`, { method: "PUT", headers, body: JSON.stringify({ note: $("edit-note").value }) });
    const entry = state.nodes.get(id);
    if (entry) {
      entry.node.label = $("edit-label").value.trim() || null;
      entry.node.note = $("edit-note").value.trim() || null;
      onSaved(entry);
    }
    await select(id);
    status.textContent = "saved";
  } catch (e) {
    status.classList.add("error");
    status.textContent = e.message;
  }
}
