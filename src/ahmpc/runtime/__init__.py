"""What the stage CLIs share, one concern a module (each imported on its own, so a stage's
``dvc.yaml`` deps name only the ones it uses):

* :mod:`~ahmpc.runtime.cli`: arguments, config and the one-line user errors (exit status 2);
* :mod:`~ahmpc.runtime.files`: atomic outputs and the scratch folders a job writes into;
* :mod:`~ahmpc.runtime.signals`: SIGINT/SIGTERM while jobs run, worker process set-up;
* :mod:`~ahmpc.runtime.pool`: :func:`~ahmpc.runtime.pool.run_pool`, the jobs of a stage on
  local processes or Ray tasks;
* :mod:`~ahmpc.runtime.resume`: finished jobs kept across runs (``<out>.partial``);
* :mod:`~ahmpc.runtime.provenance`: the fingerprint of config, inputs and code, versions;
* :mod:`~ahmpc.runtime.timing`: a stage's wall time and floor (``reports/timings/<stage>.json``);
* :mod:`~ahmpc.runtime.floor`: a stage's floor from the tally of its jobs (:mod:`ahmpc.tally`, which
  the MPC, the env, the value-function learner and SAC training feed, so it sits below them all).
"""
