// semslam viewer: the place's words in the place panel (with the operator's pin / hide) and the best-scoring
// place of a word for the search box (docs/query-api.md#place-words).
"use strict";

import { $, api, state, token } from "./common.js";

// an operator's choices for a word, by its state: [new state, button text]
const ACTIONS = { auto: [["pinned", "pin"], ["hidden", "hide"]], pinned: [["auto", "unpin"]], hidden: [["auto", "unhide"]] };

function editable() { return token() !== "" && (!state.info || state.info.mutations_enabled); }

async function setWord(placeId, word, wordState, reselect) {
  const status = $("words-status");
  status.classList.remove("error");
  try {
    await api(`/places/${placeId}/words`, {
      method: "PUT", body: JSON.stringify({ word, state: wordState }),
      headers: { "Content-Type": "application/json", "Authorization": `Bearer ${token()}` },
    });
    await reselect(placeId);
    return true;
  } catch (e) {
    status.classList.add("error");
    status.textContent = e.message;
    return false;
  }
}

// the words section of the place panel: the layout phrase, then every word with its score (pinned first, hidden last)
export function renderWords(p, reselect) {
  $("words-description").textContent = p.description || (p.word_frames ? "no dominant colour" : "no words yet");
  $("words-count").textContent = p.word_frames ? `from ${p.word_frames} frame(s)` : "";
  $("words-status").textContent = "";
  const ul = $("detail-words");
  ul.replaceChildren();
  for (const w of p.word_scores) {
    const li = document.createElement("li");
    li.className = `word ${w.state}`;
    li.dataset.word = w.word;
    li.title = `${w.kind}${w.region ? ` of the ${w.region}` : ""} · ${w.state}`;
    li.textContent = `${w.word} ${w.score.toFixed(2)}`;
    for (const [to, text] of ACTIONS[w.state]) {
      const b = document.createElement("button");
      b.type = "button";
      b.textContent = text;
      b.addEventListener("click", () => setWord(p.id, w.word, to, reselect));
      li.appendChild(b);
    }
    ul.appendChild(li);
  }
  enableWordEdits(editable());
  $("word-pin-save").onclick = async () => {
    const word = $("word-pin").value.trim();
    if (word && await setWord(p.id, word, "pinned", reselect)) $("word-pin").value = "";
  };
}

// the words' operator controls follow the token (panel.js updateEditable)
export function enableWordEdits(enabled) {
  for (const e of document.querySelectorAll("#words-section button, #word-pin")) e.disabled = !enabled;
}

// the place that matches a search text best as a place word (None when the text is not a word, or none matches)
export async function bestWordMatch(text) {
  if (!text.trim()) return null;
  try {
    const found = await api(`/places?word=${encodeURIComponent(text.trim())}&limit=1`);
    return found.places.length ? found.places[0].id : null;
  } catch (e) {
    return null;
  }
}
