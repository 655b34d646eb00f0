"""Stage ``figures``: every figure of the study from the saved records, PNG and PDF.

Reads ``reports/eval/<system>_{fixed,rl}_episodes.csv``, ``reports/rl/<system>_curve.csv``,
``reports/eval/<system>_{fixed,rl}_steps.parquet``, ``data/episode_sets/test/collision_avoidance.json`` and
``reports/ablations/collision_avoidance_episodes.csv``; writes ``reports/figures/<name>.{png,pdf}``
for ``test_costs``, ``vf_improvement``, ``training_curves``, ``ca_episode``, ``solve_time``,
``rl_horizons`` and ``ablations`` (the test set), ``reports/figures/performance_profile_<system>.png``
(the evaluation set, with ``reports/eval/<system>_baselines_episodes.csv``; the validation set
chooses the best fixed horizon shown), and ``reports/timings/figures.json``. The figures are
drawn side by side, one worker process per core and one job per figure
(:func:`ahmpc.analysis.figures.draw`); the files are the same as one after the other.
"""

from __future__ import annotations

import os
from pathlib import Path

from ahmpc.runtime.cli import cli, load, parser
from ahmpc.runtime.timing import Timer


def main(argv: list[str] | None = None) -> None:
    from ahmpc.analysis.figures import DPI, FIGURE_NAMES, FORMATS, draw, figure_jobs
    from ahmpc.runtime.pool import run_pool

    p = parser(__doc__)
    p.add_argument("--only", nargs="+", choices=list(FIGURE_NAMES), default=list(FIGURE_NAMES),
                   help="figures to draw (default: all)")
    p.add_argument("--formats", nargs="+", choices=["png", "pdf", "svg"], default=list(FORMATS),
                   help="file formats (default: png pdf)")
    p.add_argument("--dpi", type=int, default=DPI, help=f"resolution of the PNGs (default: {DPI})")
    args = p.parse_args(argv)
    cfg = load(args)
    root = Path(args.root)
    # the whole stage draws the evaluation set's profiles too
    jobs = figure_jobs(args.only, profiles=args.only == list(FIGURE_NAMES))
    with Timer(root, "figures"):
        parts = run_pool(draw, [(cfg, root, job, args.formats, args.dpi) for job in jobs], os.cpu_count() or 1,
                         "figures")
    for path in (p for part in parts for p in part):
        print(f"[figures] wrote {path}")


if __name__ == "__main__":
    cli(main)
