"""Tools around the pipeline, not DVC stages: ``bench`` (MPC benchmark), ``quick`` (every
stage with tiny budgets in a scratch copy), ``compare`` (are two pipeline runs the same),
``compile_mpc`` (fill this machine's cache of compiled NLP functions), ``bench_sac`` (SAC
gradient step per backend), ``compare_jit_schemes`` (solve time of the two compile schemes),
``multistart`` (the multi-start evidence), ``vf_effect`` (does a horizon's value function change its loop)."""
