"""Tools around the pipeline, not DVC stages: ``bench`` (MPC benchmark), ``bench_sac`` (SAC
gradient step per backend), ``quick`` (every stage with tiny budgets in a scratch copy),
``compare`` (are two pipeline runs the same), ``compile_mpc`` (fill this machine's cache of
compiled NLP functions)."""
