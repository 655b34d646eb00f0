"""The closed loop and what it reads and writes: :mod:`~ahmpc.rollout.runner` (the one closed
loop), :mod:`~ahmpc.rollout.evaluate` (a policy on stored episodes -> tidy rows),
:mod:`~ahmpc.rollout.jobs` (an evaluation job), :mod:`~ahmpc.rollout.episode_sets` (the
stored episode sets) and :mod:`~ahmpc.rollout.records` (where the records live, their
columns and loaders). Nothing here imports :mod:`ahmpc.analysis` or the stages."""
