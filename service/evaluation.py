"""Revisit metrics against ``revisits.csv`` ground truth, and the evaluator's plots.

Protocol (``../shared/datasets/README.md``): every frame's best candidate (an earlier stored frame outside the
recent window, as the mapper reports it). ``recall@1``: share of frames with a true revisit whose best candidate
is a true match. Sweeping a threshold on the best candidate's score over all frames: a claim is a true positive
when the frame has truth and the candidate is one of its matches, otherwise a false positive (this includes frames
without truth). ``recall at 100% precision``: highest recall before the first false positive. ``AUC-PR``: average
precision (sum over true positives of precision x recall step), the area under the stepwise PR curve.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np


def load_truth(path: str | Path) -> dict[int, set[int]]:
    """``frame,match`` rows -> {frame: {matches}}; ValueError naming the file and line on bad rows."""
    p = Path(path)
    truth: dict[int, set[int]] = {}
    with p.open(newline="") as f:
        reader = csv.DictReader(f)
        if reader.fieldnames is None or not {"frame", "match"} <= set(reader.fieldnames):
            raise ValueError(f"{p}: expected a header with columns frame,match")
        for line, row in enumerate(reader, start=2):
            try:
                truth.setdefault(int(row["frame"]), set()).add(int(row["match"]))
            except (TypeError, ValueError):
                raise ValueError(f"{p}:{line}: bad row {row}") from None
    return truth


def load_results(path: str | Path) -> list[dict]:
    p = Path(path)
    out = []
    with p.open() as f:
        for line_no, line in enumerate(f, start=1):
            if not line.strip():
                continue
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError as exc:
                raise ValueError(f"{p}:{line_no}: not JSON: {exc}") from None
    return out


class TruthMismatchError(ValueError):
    """The truth file does not describe the results' frames (a wrong file, or results of another sequence)."""


def check_truth(frames: np.ndarray, truth: dict[int, set[int]], *, restrict: bool = False) -> dict[int, set[int]]:
    """The truth to score ``frames`` against; ``TruthMismatchError`` when it cannot be theirs.

    Refused: a negative index; a frame or match beyond the last result frame (unless ``restrict``, which keeps only
    the rows whose frame and match are both among the results, e.g. after ``run-sequence --limit``); truth rows
    but no truth frame among the results. An empty truth (a sequence without revisits) is accepted.
    """
    if not truth:
        return truth
    have = {int(f) for f in np.asarray(frames).tolist()}
    last = max(have) if have else -1
    rows = [(f, m) for f, ms in truth.items() for m in ms]
    negative = [r for r in rows if r[0] < 0 or r[1] < 0]
    if negative:
        raise TruthMismatchError(f"negative frame index in the truth: frame,match {negative[0][0]},{negative[0][1]}")
    if restrict:
        kept: dict[int, set[int]] = {}
        for f, m in rows:
            if f in have and m in have:
                kept.setdefault(f, set()).add(m)
        truth = kept
    else:
        beyond = [r for r in rows if r[0] > last or r[1] > last]
        if beyond:
            raise TruthMismatchError(
                f"{len(beyond)} of {len(rows)} truth rows name frames beyond the results' last frame {last} (e.g. "
                f"frame,match {beyond[0][0]},{beyond[0][1]}): the truth of another sequence? (--restrict-truth "
                "scores only the rows within the results, e.g. after run-sequence --limit)")
    if not any(f in have for f in truth):
        raise TruthMismatchError(f"no truth frame is among the {len(have)} result frames: nothing to score")
    return truth


def best_candidates(results: list[dict]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(frame, best candidate frame or -1, score or -inf) per result line."""
    frames = np.array([int(r["frame"]) for r in results], np.int64)
    best = np.full(len(results), -1, np.int64)
    score = np.full(len(results), -np.inf)
    for i, r in enumerate(results):
        cands = r.get("candidates") or []
        if cands:
            top = max(cands, key=lambda c: c["score"])
            best[i], score[i] = int(top["frame"]), float(top["score"])
    return frames, best, score


@dataclass
class RevisitMetrics:
    recall_at_1: float
    recall_at_100p: float
    auc_pr: float
    n_truth: int
    n_frames: int
    precision: np.ndarray  # PR curve, one point per claim in descending score order
    recall: np.ndarray
    thresholds: np.ndarray

    def summary(self) -> dict:
        return {"recall@1": round(self.recall_at_1, 4), "recall@100%P": round(self.recall_at_100p, 4),
                "AUC-PR": round(self.auc_pr, 4), "frames_with_truth": self.n_truth, "frames": self.n_frames}


def revisit_metrics(frames: np.ndarray, best: np.ndarray, score: np.ndarray,
                    truth: dict[int, set[int]]) -> RevisitMetrics:
    frames = np.asarray(frames)
    n_truth = sum(1 for f in truth if f in set(frames.tolist())) or len(truth)
    correct = np.array([b >= 0 and int(b) in truth.get(int(f), ()) for f, b in zip(frames, best, strict=True)],
                       bool)
    has_truth = np.array([int(f) in truth for f in frames], bool)
    r1 = float(correct[has_truth].sum() / max(n_truth, 1))
    claim = np.flatnonzero(best >= 0)
    order = claim[np.argsort(-score[claim], kind="stable")]
    tp = np.cumsum(correct[order])
    fp = np.cumsum(~correct[order])
    recall = tp / max(n_truth, 1)
    precision = tp / np.maximum(tp + fp, 1)
    if len(order) == 0:
        r100 = 0.0
    else:
        first_fp = int(np.argmax(fp > 0)) if (fp > 0).any() else len(order)
        # claims tied in score with the first false positive cannot be separated from it
        if first_fp < len(order):
            thr = score[order[first_fp]]
            ok = score[order[:first_fp]] > thr
            r100 = float(recall[:first_fp][ok].max()) if ok.any() else 0.0
        else:
            r100 = float(recall[-1])
    ap = float(np.sum(np.diff(np.concatenate([[0.0], recall])) * precision)) if len(order) else 0.0
    return RevisitMetrics(r1, r100, ap, n_truth, len(frames), precision, recall, score[order])


def plot_pr(m: RevisitMetrics, path: str | Path, title: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4), dpi=120)
    ax.step(np.concatenate([[0], m.recall]), np.concatenate([[1], m.precision]), where="post")
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.set_title(title or f"revisits: R@1 {m.recall_at_1:.2f}, R@100%P {m.recall_at_100p:.2f}, "
                          f"AUC {m.auc_pr:.2f}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_similarity(results: list[dict], path: str | Path, threshold: float | None = None,
                    truth: dict[int, set[int]] | None = None) -> None:
    """Thesis Fig. 7.1 as a readable picture: similarity score per frame, new places marked, revisits below."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    frames = np.array([r["frame"] for r in results])
    sim = np.array([np.nan if r.get("similarity") is None else r["similarity"] for r in results], float)
    new = np.array([bool(r.get("new_place")) for r in results])
    rev = np.array([r.get("revisit") is not None for r in results])
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(max(6, min(24, len(frames) / 40)), 5), dpi=120, sharex=True,
                                  gridspec_kw={"height_ratios": [3, 1]})
    ax.plot(frames, sim, lw=0.8, color="tab:blue", label="similarity score (FIS)")
    for f in frames[new]:
        ax.axvline(f, color="tab:red", lw=0.5, alpha=0.5)
    ax.plot([], [], color="tab:red", lw=0.5, label="new place")
    if threshold is not None:
        ax.axhline(threshold, color="k", ls="--", lw=0.8, label=f"place threshold {threshold:g}")
    ax.set_ylabel("similarity score")
    ax.set_ylim(0, 10)
    ax.legend(loc="lower right", fontsize=7)
    _, best, score = best_candidates(results)
    ok = np.isfinite(score)
    ax2.plot(frames[ok], score[ok], ".", ms=2, color="tab:gray", label="best revisit score")
    ax2.plot(frames[rev], score[rev], ".", ms=3, color="tab:green", label="revisit")
    if truth:
        tf = np.array(sorted(truth))
        ax2.plot(tf, np.zeros(len(tf)), "|", color="tab:orange", ms=4, label="true revisit")
    ax2.set_xlabel("frame")
    ax2.set_ylabel("revisit score")
    ax2.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
