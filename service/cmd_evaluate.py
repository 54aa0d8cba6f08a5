"""``semslam evaluate results.jsonl --truth revisits.csv``: revisit metrics and plots of a run-sequence result.

Prints recall@1, recall at 100% precision and AUC-PR (service/evaluation.py has the protocol), writes a PR curve
PNG and a plot of the FIS similarity score over frames with the place boundaries marked (thesis Fig. 7.1).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

HELP = "revisit metrics (recall@1, recall at 100% precision, AUC-PR) and plots for run-sequence results"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("results", help="JSONL written by `semslam run-sequence`")
    parser.add_argument("--truth", required=True, help="revisits.csv (columns frame,match; 0-based indices)")
    parser.add_argument("--pr-plot", default=None, help="PR curve PNG (default: <results>.pr.png)")
    parser.add_argument("--similarity-plot", default=None,
                        help="similarity-over-frames PNG (default: <results>.similarity.png)")
    parser.add_argument("--place-threshold", type=float, default=None,
                        help="place threshold to draw on the similarity plot (e.g. 5.0 for the thesis resolver, "
                        "core.category_threshold for the category resolver; default: none)")
    parser.add_argument("--restrict-truth", action="store_true",
                        help="score only the truth rows whose frame and match are both in the results (e.g. after "
                        "run-sequence --limit); default: truth beyond the results is an error")
    parser.add_argument("--json", action="store_true", help="print the metrics as one JSON object")


def run(args: argparse.Namespace) -> int:
    from service.evaluation import (
        TruthMismatchError,
        best_candidates,
        check_truth,
        load_results,
        load_truth,
        plot_pr,
        plot_similarity,
        revisit_metrics,
    )

    try:
        results = load_results(args.results)
        truth = load_truth(args.truth)
    except (OSError, ValueError) as exc:
        print(f"semslam evaluate: {exc}", file=sys.stderr)
        return 2
    if not results:
        print(f"semslam evaluate: {args.results}: no results", file=sys.stderr)
        return 2
    try:
        frames, best, score = best_candidates(results)
    except (KeyError, TypeError, ValueError) as exc:
        print(f"semslam evaluate: {args.results}: not run-sequence results ({exc!r})", file=sys.stderr)
        return 2
    try:
        truth = check_truth(frames, truth, restrict=args.restrict_truth)
    except TruthMismatchError as exc:  # nothing is scored and no plot is (over)written
        print(f"semslam evaluate: {args.truth} does not match {args.results}: {exc}", file=sys.stderr)
        return 2
    m = revisit_metrics(frames, best, score, truth)
    stem = Path(args.results)
    pr_path = Path(args.pr_plot) if args.pr_plot else stem.with_suffix(".pr.png")
    sim_path = Path(args.similarity_plot) if args.similarity_plot else stem.with_suffix(".similarity.png")
    plot_pr(m, pr_path, title=f"{stem.name}: R@1 {m.recall_at_1:.3f}  R@100%P {m.recall_at_100p:.3f}  "
                              f"AUC-PR {m.auc_pr:.3f}")
    plot_similarity(results, sim_path, threshold=args.place_threshold, truth=truth)
    summary = m.summary()
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"frames            {m.n_frames}")
        print(f"frames with truth {m.n_truth}")
        print(f"recall@1          {m.recall_at_1:.4f}")
        print(f"recall@100%P      {m.recall_at_100p:.4f}")
        print(f"AUC-PR            {m.auc_pr:.4f}")
        print(f"plots             {pr_path}  {sim_path}")
    return 0
