"""What the study's records say: :mod:`~ahmpc.analysis.statistics` (tables, ablation
comparisons), :mod:`~ahmpc.analysis.intervals` (bootstrap intervals, rliable),
:mod:`~ahmpc.analysis.metrics` (the numbers of ``metrics.json``), :mod:`~ahmpc.analysis.markdown`
and :mod:`~ahmpc.analysis.report` (the results page), :mod:`~ahmpc.analysis.figures` and
:mod:`~ahmpc.analysis.notebook` (helpers of the analysis notebooks). It reads the records of
:mod:`ahmpc.rollout` and never runs the MPC's closed loop itself."""
