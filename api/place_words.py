"""Place words in the map API (``semslam_core.place_words`` scores as stored by ``storage.words``): the words and
layout phrase of a place summary, the word list of a place detail, and the target of a ``target_word`` path."""

from __future__ import annotations

from typing import Any

from semslam_core.place_words import LISTED_SCORE, WORDS, describe, listed

from .models import PlaceWord


def _hidden(words) -> list[str]:
    return [w for w, st in words.states.items() if st == "hidden"]


def summary_words(words) -> dict[str, Any]:
    """``words`` (listed, best first: pinned, then by score) and ``description`` of a ``PlaceWordsRecord``."""
    scores = words.scores()
    return {"words": [w for w, _s, _st in listed(scores, words.states)],
            "description": describe(scores, _hidden(words))}


def word_scores(words) -> list[PlaceWord]:
    """A place's words for its detail: the listed ones (pinned first, then by score), then the hidden ones."""
    scores = words.scores()
    rows = listed(scores, words.states)
    rows += sorted(((w, scores.get(w, 0.0), "hidden") for w in _hidden(words)), key=lambda r: (-r[1], r[0]))
    return [PlaceWord(word=w, score=round(sc, 4), kind=WORDS[w].kind, region=WORDS[w].region, state=st)
            for w, sc, st in rows if w in WORDS]


def word_target(store, graph, source: int, words: list[str], kinds) -> tuple[int, float]:
    """The place a ``target_word`` path goes to: of the places matching all ``words`` (as ``places?word=``), the
    best-scoring one ``source`` can reach over ``kinds`` (ties: fewer hops, then the smaller id); when none is
    reachable, the best match overall (the path is then not found). ``LookupError`` when no place matches."""
    found, _total = store.search_places_by_words(words, min_score=LISTED_SCORE)
    if not found:
        raise LookupError(f"no place matches the word(s) {', '.join(words)}")
    try:
        hops = graph.hops_from(source, kinds=kinds)
    except KeyError:  # (storage.NotFoundError) committed after the graph's last refresh: it reaches nothing yet
        hops = {}
    reachable = [(-score, hops[pid], pid) for pid, score in found if pid in hops]
    if reachable:
        neg, _hops, pid = min(reachable)
        return pid, -neg
    return found[0]
