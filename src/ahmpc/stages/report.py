"""Stage ``report``: ``reports/metrics.json`` and the generated results page ``reports/results.md``.

Reads ``reports/eval/<system>_{fixed,rl}_episodes.csv``, ``reports/rl/<system>_curve.csv``,
``reports/timings/*.json`` and the MPC benchmarks the stages' floors used; the page links the
figures of the ``figures`` stage (``reports/figures/<name>.png``). The parts of the report (each
system's protocol and learner screen, the design choices) are computed in parallel, one worker
process per core (:func:`ahmpc.analysis.report.report_part`); the outputs are the same as one
after the other. No timing file of its own (it would be one of its own inputs).
"""

from __future__ import annotations

import json
import os

from ahmpc.runtime.cli import cli, load, parser


def main(argv: list[str] | None = None) -> None:
    from ahmpc.analysis.report import report_jobs, report_part, write_outputs
    from ahmpc.rollout.records import Records
    from ahmpc.runtime.pool import run_pool

    p = parser(__doc__)
    args = p.parse_args(argv)
    cfg = load(args)
    root = Records(args.root).root
    jobs = report_jobs()
    parts = run_pool(report_part, [(root, cfg, *job) for job in jobs], os.cpu_count() or 1, "report")
    results, metrics = write_outputs(cfg, root, dict(zip(jobs, parts)))
    print(f"[report] wrote {results} and {metrics}")
    for system, m in json.loads(metrics.read_text()).items():
        print(f"[report] {system}: best fixed N={m['best_fixed_horizon']} ({m['best_fixed_cost']}), "
              f"RL {m['rl_cost_mean']} ({m['rl_improvement_pct']} % better), "
              f"convergence {m['convergence_steps']} steps")


if __name__ == "__main__":
    cli(main)
