# The study as a DAG. Each stage lists exactly the params sections and source it reads
# (the source deps are the import closure of its module: tests/test_dvc_deps.py checks them).
# dvc runs stages one after another; stages with heavy work use both cores internally.
# Every output is `persist: true`: DVC would otherwise delete it before the stage runs, i.e.
# before the stage has checked its inputs; each stage replaces its outputs atomically itself.
# Every output is in git (`cache: false`): a fresh clone holds the study's records and
# `dvc status` is clean there, and a study stopped part way resumes on another machine from
# its finished stages. The bulk a stage also writes under data/ (collections, every episode
# set's step rows, recordings, SAC training states) is that run's scratch, in neither git nor
# DVC; `make recordings` rebuilds the test-set recordings from models/.
stages:
  make_episode_sets:
    cmd: python -m ahmpc.stages.make_episode_sets
    deps:
      - src/ahmpc/__init__.py
      - src/ahmpc/config.py
      - src/ahmpc/envs/__init__.py
      - src/ahmpc/envs/cart_pendulum.py
      - src/ahmpc/envs/collision_avoidance.py
      - src/ahmpc/envs/plant.py
      - src/ahmpc/errors.py
      - src/ahmpc/logging/__init__.py
      - src/ahmpc/logging/scene.py
      - src/ahmpc/registration.py
      - src/ahmpc/rollout/__init__.py
      - src/ahmpc/rollout/episode_sets.py
      - src/ahmpc/rollout/records.py
      - src/ahmpc/runtime/__init__.py
      - src/ahmpc/runtime/cli.py
      - src/ahmpc/runtime/files.py
      - src/ahmpc/runtime/floor.py
      - src/ahmpc/runtime/timing.py
      - src/ahmpc/seeding.py
      - src/ahmpc/stages/__init__.py
      - src/ahmpc/stages/make_episode_sets.py
      - src/ahmpc/supervise.py
      - src/ahmpc/systems
      - src/ahmpc/tally.py
    params:
      - cart_pendulum
      - collision_avoidance
      - validation
      - test
      - evaluation
      - mpc.horizon_max
    outs:
      - data/episode_sets:
          cache: false
          persist: true
      - reports/timings/make_episode_sets.json:
          cache: false
          persist: true

  collect_fixed_horizon:
    matrix:
      system: [cart_pendulum, collision_avoidance]
    cmd: python -m ahmpc.stages.collect_fixed_horizon --system ${item.system}
    deps:
      - src/ahmpc/__init__.py
      - src/ahmpc/agents/__init__.py
      - src/ahmpc/collect.py
      - src/ahmpc/config.py
      - src/ahmpc/envs
      - src/ahmpc/errors.py
      - src/ahmpc/logging/__init__.py
      - src/ahmpc/logging/scene.py
      - src/ahmpc/mpc
      - src/ahmpc/registration.py
      - src/ahmpc/rollout/__init__.py
      - src/ahmpc/rollout/records.py
      - src/ahmpc/rollout/runner.py
      - src/ahmpc/runtime
      - src/ahmpc/seeding.py
      - src/ahmpc/stages/__init__.py
      - src/ahmpc/stages/collect_fixed_horizon.py
      - src/ahmpc/supervise.py
      - src/ahmpc/systems
      - src/ahmpc/tally.py
      - src/ahmpc/value_function.py
    params:
      - ${item.system}
      - mpc
      - value_function
      - collect
    outs:
      - models/${item.system}/fixed:
          cache: false
          persist: true
      - reports/fixed/${item.system}_collection.csv:
          cache: false
          persist: true
      - reports/timings/collect_fixed_horizon_${item.system}.json:
          cache: false
          persist: true

  evaluate_fixed_horizons:
    matrix:
      system: [cart_pendulum, collision_avoidance]
    cmd: python -m ahmpc.stages.evaluate_fixed_horizons --system ${item.system}
    deps:
      - src/ahmpc/__init__.py
      - src/ahmpc/agents/__init__.py
      - src/ahmpc/config.py
      - src/ahmpc/envs
      - src/ahmpc/errors.py
      - src/ahmpc/logging
      - src/ahmpc/mpc
      - src/ahmpc/registration.py
      - src/ahmpc/rollout
      - src/ahmpc/runtime
      - src/ahmpc/seeding.py
      - src/ahmpc/stages/__init__.py
      - src/ahmpc/stages/evaluate_fixed_horizons.py
      - src/ahmpc/stages/inputs.py
      - src/ahmpc/supervise.py
      - src/ahmpc/systems
      - src/ahmpc/tally.py
      - src/ahmpc/value_function.py
      - data/episode_sets/validation/${item.system}.json
      - data/episode_sets/test/${item.system}.json
      - data/episode_sets/evaluation/${item.system}.json
      - models/${item.system}/fixed
    params:
      - ${item.system}
      - mpc
      - horizon_policy.${item.system}
      - collect.horizons
      - collect.replicates
      - recordings
    outs:
      - reports/eval/${item.system}_fixed_steps.parquet:
          cache: false
          persist: true
      - reports/eval/${item.system}_fixed_episodes.csv:
          cache: false
          persist: true
      - reports/timings/evaluate_fixed_horizons_${item.system}.json:
          cache: false
          persist: true

  ablations:
    cmd: python -m ahmpc.stages.ablations
    deps:
      - src/ahmpc/__init__.py
      - src/ahmpc/agents/__init__.py
      - src/ahmpc/collect.py
      - src/ahmpc/config.py
      - src/ahmpc/envs
      - src/ahmpc/errors.py
      - src/ahmpc/logging
      - src/ahmpc/mpc
      - src/ahmpc/registration.py
      - src/ahmpc/rollout
      - src/ahmpc/runtime/__init__.py
      - src/ahmpc/runtime/cli.py
      - src/ahmpc/runtime/files.py
      - src/ahmpc/runtime/floor.py
      - src/ahmpc/runtime/pool.py
      - src/ahmpc/runtime/signals.py
      - src/ahmpc/runtime/timing.py
      - src/ahmpc/seeding.py
      - src/ahmpc/stages/__init__.py
      - src/ahmpc/stages/ablations.py
      - src/ahmpc/stages/inputs.py
      - src/ahmpc/supervise.py
      - src/ahmpc/systems
      - src/ahmpc/tally.py
      - src/ahmpc/value_function.py
      - data/episode_sets
    params:
      - collision_avoidance
      - mpc
      - value_function
      - collect
      - horizon_policy
      - ablations
      - validation
    outs:
      - reports/ablations/collision_avoidance_episodes.csv:
          cache: false
          persist: true
      - reports/timings/ablations.json:
          cache: false
          persist: true

  learner_ablations:
    # the learner's options (ablations.learner_*), each trained with ablations.learner_seeds and scored on validation
    cmd: python -m ahmpc.stages.learner_ablations
    deps:
      - src/ahmpc/agents/learned.py
      - src/ahmpc/agents/ppo.py
      - src/ahmpc/__init__.py
      - src/ahmpc/agents/__init__.py
      - src/ahmpc/agents/sac.py
      - src/ahmpc/analysis/__init__.py
      - src/ahmpc/analysis/intervals.py
      - src/ahmpc/analysis/rliable_import.py
      - src/ahmpc/analysis/statistics.py
      - src/ahmpc/artifacts.py
      - src/ahmpc/collect.py
      - src/ahmpc/config.py
      - src/ahmpc/envs
      - src/ahmpc/errors.py
      - src/ahmpc/logging
      - src/ahmpc/mpc
      - src/ahmpc/stages/recipe.py
      - src/ahmpc/registration.py
      - src/ahmpc/rollout
      - src/ahmpc/runtime
      - src/ahmpc/seeding.py
      - src/ahmpc/stages/__init__.py
      - src/ahmpc/stages/ablations.py
      - src/ahmpc/stages/inputs.py
      - src/ahmpc/stages/learner_ablations.py
      - src/ahmpc/stages/train_horizon_policy.py
      - src/ahmpc/supervise.py
      - src/ahmpc/systems
      - src/ahmpc/tally.py
      - src/ahmpc/train.py
      - src/ahmpc/value_function.py
      - data/episode_sets
      - models/cart_pendulum/fixed
      - models/collision_avoidance/fixed
      - reports/eval/cart_pendulum_fixed_episodes.csv
      - reports/eval/collision_avoidance_fixed_episodes.csv
    params:
      - cart_pendulum
      - collision_avoidance
      - mpc
      - value_function
      - horizon_policy
      - sac
      - ppo
      - learner.checkpoint
      - learner.action
      - learner.delta
      - learner.hold
      - learner.change_penalty
      - learner.previous_N
      - learner.observations
      - learner.margin_alpha
      - learner.normalize
      - learner.value_function
      - learner.buffer
      - collect.horizons
      - collect.replicates
      - ablations
      - statistics
      - validation
    outs:
      - reports/ablations/learner_runs:
          cache: false
          persist: true
      - reports/ablations/cart_pendulum_learner_episodes.csv:
          cache: false
          persist: true
      - reports/ablations/collision_avoidance_learner_episodes.csv:
          cache: false
          persist: true
      - reports/ablations/cart_pendulum_learner_recipe.json:
          cache: false
          persist: true
      - reports/ablations/collision_avoidance_learner_recipe.json:
          cache: false
          persist: true
      - reports/timings/learner_ablations.json:
          cache: false
          persist: true

  train_horizon_policy:
    # one stage for both systems: its 6 runs share both cores (see the stage docstring)
    cmd: python -m ahmpc.stages.train_horizon_policy
    deps:
      - src/ahmpc/agents/learned.py
      - src/ahmpc/agents/ppo.py
      - src/ahmpc/__init__.py
      - src/ahmpc/agents/__init__.py
      - src/ahmpc/agents/sac.py
      - src/ahmpc/analysis/__init__.py
      - src/ahmpc/analysis/intervals.py
      - src/ahmpc/analysis/rliable_import.py
      - src/ahmpc/artifacts.py
      - src/ahmpc/config.py
      - src/ahmpc/envs
      - src/ahmpc/errors.py
      - src/ahmpc/logging
      - src/ahmpc/mpc
      - src/ahmpc/stages/recipe.py
      - src/ahmpc/registration.py
      - src/ahmpc/rollout/__init__.py
      - src/ahmpc/rollout/episode_sets.py
      - src/ahmpc/rollout/evaluate.py
      - src/ahmpc/rollout/records.py
      - src/ahmpc/rollout/runner.py
      - src/ahmpc/runtime
      - src/ahmpc/seeding.py
      - src/ahmpc/stages/__init__.py
      - src/ahmpc/stages/inputs.py
      - src/ahmpc/stages/train_horizon_policy.py
      - src/ahmpc/supervise.py
      - src/ahmpc/systems
      - src/ahmpc/tally.py
      - src/ahmpc/train.py
      - src/ahmpc/value_function.py
      - data/episode_sets
      - models/cart_pendulum/fixed
      - models/collision_avoidance/fixed
      - reports/eval/cart_pendulum_fixed_episodes.csv
      - reports/eval/collision_avoidance_fixed_episodes.csv
      - reports/ablations/cart_pendulum_learner_recipe.json
      - reports/ablations/collision_avoidance_learner_recipe.json
    params:
      - cart_pendulum
      - collision_avoidance
      - mpc
      - value_function
      - horizon_policy
      - sac
      - ppo
      - learner
      - collect.horizons
      - collect.replicates
    outs:
      - models/cart_pendulum/rl:
          cache: false
          persist: true
      - models/collision_avoidance/rl:
          cache: false
          persist: true
      - reports/rl:
          cache: false
          persist: true
      - reports/timings/train_horizon_policy.json:
          cache: false
          persist: true

  evaluate_horizon_policy:
    cmd: python -m ahmpc.stages.evaluate_horizon_policy
    deps:
      - src/ahmpc/agents/learned.py
      - src/ahmpc/agents/ppo.py
      - src/ahmpc/__init__.py
      - src/ahmpc/agents/__init__.py
      - src/ahmpc/agents/sac.py
      - src/ahmpc/artifacts.py
      - src/ahmpc/config.py
      - src/ahmpc/envs
      - src/ahmpc/errors.py
      - src/ahmpc/logging
      - src/ahmpc/mpc
      - src/ahmpc/stages/recipe.py
      - src/ahmpc/registration.py
      - src/ahmpc/rollout
      - src/ahmpc/runtime
      - src/ahmpc/seeding.py
      - src/ahmpc/stages/__init__.py
      - src/ahmpc/stages/evaluate_horizon_policy.py
      - src/ahmpc/stages/inputs.py
      - src/ahmpc/supervise.py
      - src/ahmpc/systems
      - src/ahmpc/tally.py
      - src/ahmpc/value_function.py
      - data/episode_sets
      - models/cart_pendulum/rl
      - models/collision_avoidance/rl
      - reports/ablations/cart_pendulum_learner_recipe.json
      - reports/ablations/collision_avoidance_learner_recipe.json
    params:
      - cart_pendulum
      - collision_avoidance
      - mpc
      - horizon_policy
      - sac.seeds
      - sac.backend
      - learner
      - collect.horizons
      - recordings
    outs:
      - reports/eval/cart_pendulum_rl_steps.parquet:
          cache: false
          persist: true
      - reports/eval/collision_avoidance_rl_steps.parquet:
          cache: false
          persist: true
      - reports/eval/cart_pendulum_rl_episodes.csv:
          cache: false
          persist: true
      - reports/eval/collision_avoidance_rl_episodes.csv:
          cache: false
          persist: true
      - reports/timings/evaluate_horizon_policy.json:
          cache: false
          persist: true

  train_supervised_predictor:
    # the supervised horizon predictors (Gardezi and Hasan 2018) of both systems, one per value-function replicate
    cmd: python -m ahmpc.stages.train_supervised_predictor
    deps:
      - src/ahmpc/__init__.py
      - src/ahmpc/agents/__init__.py
      - src/ahmpc/agents/baselines.py
      - src/ahmpc/artifacts.py
      - src/ahmpc/config.py
      - src/ahmpc/envs
      - src/ahmpc/errors.py
      - src/ahmpc/logging/__init__.py
      - src/ahmpc/logging/scene.py
      - src/ahmpc/mpc
      - src/ahmpc/registration.py
      - src/ahmpc/rollout/__init__.py
      - src/ahmpc/rollout/episode_sets.py
      - src/ahmpc/rollout/records.py
      - src/ahmpc/runtime/__init__.py
      - src/ahmpc/runtime/cli.py
      - src/ahmpc/runtime/files.py
      - src/ahmpc/runtime/floor.py
      - src/ahmpc/runtime/pool.py
      - src/ahmpc/runtime/signals.py
      - src/ahmpc/runtime/timing.py
      - src/ahmpc/seeding.py
      - src/ahmpc/stages/__init__.py
      - src/ahmpc/stages/inputs.py
      - src/ahmpc/stages/train_supervised_predictor.py
      - src/ahmpc/supervise.py
      - src/ahmpc/systems
      - src/ahmpc/tally.py
      - src/ahmpc/value_function.py
      - models/cart_pendulum/fixed
      - models/collision_avoidance/fixed
    params:
      - cart_pendulum
      - collision_avoidance
      - mpc
      - horizon_policy
      - collect.replicates
      - baselines.supervised
    outs:
      - models/cart_pendulum/supervised.safetensors:
          cache: false
          persist: true
      - models/collision_avoidance/supervised.safetensors:
          cache: false
          persist: true
      - reports/baselines/cart_pendulum_supervised.json:
          cache: false
          persist: true
      - reports/baselines/collision_avoidance_supervised.json:
          cache: false
          persist: true
      - reports/timings/train_supervised_predictor.json:
          cache: false
          persist: true

  evaluate_baselines:
    # iterative deepening (its value function chosen on validation) and the supervised predictor
    cmd: python -m ahmpc.stages.evaluate_baselines
    deps:
      - src/ahmpc/__init__.py
      - src/ahmpc/agents/__init__.py
      - src/ahmpc/agents/baselines.py
      - src/ahmpc/artifacts.py
      - src/ahmpc/config.py
      - src/ahmpc/envs
      - src/ahmpc/errors.py
      - src/ahmpc/logging
      - src/ahmpc/mpc
      - src/ahmpc/registration.py
      - src/ahmpc/rollout
      - src/ahmpc/runtime
      - src/ahmpc/seeding.py
      - src/ahmpc/stages/__init__.py
      - src/ahmpc/stages/evaluate_baselines.py
      - src/ahmpc/stages/inputs.py
      - src/ahmpc/supervise.py
      - src/ahmpc/systems
      - src/ahmpc/tally.py
      - src/ahmpc/value_function.py
      - data/episode_sets
      - models/cart_pendulum/fixed
      - models/collision_avoidance/fixed
      - models/cart_pendulum/supervised.safetensors
      - models/collision_avoidance/supervised.safetensors
    params:
      - cart_pendulum
      - collision_avoidance
      - mpc
      - horizon_policy
      - collect.replicates
      - baselines
      - recordings
    outs:
      - reports/eval/cart_pendulum_baselines_steps.parquet:
          cache: false
          persist: true
      - reports/eval/collision_avoidance_baselines_steps.parquet:
          cache: false
          persist: true
      - reports/eval/cart_pendulum_baselines_episodes.csv:
          cache: false
          persist: true
      - reports/eval/collision_avoidance_baselines_episodes.csv:
          cache: false
          persist: true
      - reports/baselines/cart_pendulum_choice.json:
          cache: false
          persist: true
      - reports/baselines/collision_avoidance_choice.json:
          cache: false
          persist: true
      - reports/timings/evaluate_baselines.json:
          cache: false
          persist: true

  evaluate_headroom:
    # the value-function matrix (validation), the best (horizon, value function) pair, the rollout bound
    cmd: python -m ahmpc.stages.evaluate_headroom
    deps:
      - src/ahmpc/__init__.py
      - src/ahmpc/agents/__init__.py
      - src/ahmpc/agents/headroom.py
      - src/ahmpc/analysis/__init__.py
      - src/ahmpc/analysis/intervals.py
      - src/ahmpc/analysis/rliable_import.py
      - src/ahmpc/config.py
      - src/ahmpc/envs
      - src/ahmpc/errors.py
      - src/ahmpc/logging
      - src/ahmpc/mpc
      - src/ahmpc/registration.py
      - src/ahmpc/rollout
      - src/ahmpc/runtime
      - src/ahmpc/seeding.py
      - src/ahmpc/stages/__init__.py
      - src/ahmpc/stages/evaluate_headroom.py
      - src/ahmpc/stages/inputs.py
      - src/ahmpc/supervise.py
      - src/ahmpc/systems
      - src/ahmpc/tally.py
      - src/ahmpc/value_function.py
      - data/episode_sets
      - models/cart_pendulum/fixed
      - models/collision_avoidance/fixed
      - reports/eval/cart_pendulum_fixed_episodes.csv
      - reports/eval/collision_avoidance_fixed_episodes.csv
    params:
      - cart_pendulum
      - collision_avoidance
      - mpc
      - horizon_policy
      - collect.horizons
      - collect.replicates
      - headroom
      - recordings
    outs:
      - reports/eval/cart_pendulum_headroom_steps.parquet:
          cache: false
          persist: true
      - reports/eval/collision_avoidance_headroom_steps.parquet:
          cache: false
          persist: true
      - reports/eval/cart_pendulum_headroom_episodes.csv:
          cache: false
          persist: true
      - reports/eval/collision_avoidance_headroom_episodes.csv:
          cache: false
          persist: true
      - reports/headroom:
          cache: false
          persist: true
      - reports/timings/evaluate_headroom.json:
          cache: false
          persist: true

  notebooks:
    # executes the analysis notebooks headlessly; they read pipeline outputs only
    cmd: python -m ahmpc.stages.notebooks
    deps:
      - src/ahmpc/__init__.py
      - src/ahmpc/analysis/__init__.py
      - src/ahmpc/analysis/intervals.py
      - src/ahmpc/analysis/notebook.py
      - src/ahmpc/analysis/rliable_import.py
      - src/ahmpc/config.py
      - src/ahmpc/errors.py
      - src/ahmpc/registration.py
      - src/ahmpc/rollout/__init__.py
      - src/ahmpc/rollout/records.py
      - src/ahmpc/runtime/__init__.py
      - src/ahmpc/runtime/cli.py
      - src/ahmpc/runtime/files.py
      - src/ahmpc/runtime/floor.py
      - src/ahmpc/runtime/pool.py
      - src/ahmpc/runtime/signals.py
      - src/ahmpc/runtime/timing.py
      - src/ahmpc/stages/__init__.py
      - src/ahmpc/stages/notebooks.py
      - src/ahmpc/supervise.py
      - src/ahmpc/tally.py
      - src/ahmpc/value_function.py
      - notebooks/vf_ablation.py
      - notebooks/learned_horizon.py
      - reports/eval/cart_pendulum_fixed_episodes.csv
      - reports/eval/cart_pendulum_rl_episodes.csv
      - reports/eval/collision_avoidance_fixed_episodes.csv
      - reports/eval/collision_avoidance_rl_episodes.csv
      - reports/eval/cart_pendulum_fixed_steps.parquet
      - reports/eval/cart_pendulum_rl_steps.parquet
      - reports/eval/collision_avoidance_fixed_steps.parquet
      - reports/eval/collision_avoidance_rl_steps.parquet
      - models/cart_pendulum/fixed
      - models/collision_avoidance/fixed
      - models/cart_pendulum/rl
      - models/collision_avoidance/rl
    params:
      - cart_pendulum.reference_period
      - mpc.horizon_max
    outs:
      - reports/notebooks:
          cache: false
          persist: true
      - reports/timings/notebooks.json:
          cache: false
          persist: true

  figures:
    cmd: python -m ahmpc.stages.figures
    deps:
      - src/ahmpc/__init__.py
      - src/ahmpc/analysis/__init__.py
      - src/ahmpc/analysis/figures.py
      - src/ahmpc/analysis/intervals.py
      - src/ahmpc/analysis/markdown.py
      - src/ahmpc/analysis/metrics.py
      - src/ahmpc/analysis/rliable_import.py
      - src/ahmpc/analysis/statistics.py
      - src/ahmpc/config.py
      - src/ahmpc/envs/__init__.py
      - src/ahmpc/envs/cart_pendulum.py
      - src/ahmpc/envs/collision_avoidance.py
      - src/ahmpc/envs/plant.py
      - src/ahmpc/errors.py
      - src/ahmpc/logging/__init__.py
      - src/ahmpc/logging/scene.py
      - src/ahmpc/registration.py
      - src/ahmpc/rollout/__init__.py
      - src/ahmpc/rollout/episode_sets.py
      - src/ahmpc/rollout/records.py
      - src/ahmpc/runtime/__init__.py
      - src/ahmpc/runtime/cli.py
      - src/ahmpc/runtime/files.py
      - src/ahmpc/runtime/floor.py
      - src/ahmpc/runtime/pool.py
      - src/ahmpc/runtime/signals.py
      - src/ahmpc/runtime/timing.py
      - src/ahmpc/seeding.py
      - src/ahmpc/stages/__init__.py
      - src/ahmpc/stages/figures.py
      - src/ahmpc/supervise.py
      - src/ahmpc/systems
      - src/ahmpc/tally.py
      - reports/eval/cart_pendulum_fixed_episodes.csv
      - reports/eval/cart_pendulum_rl_episodes.csv
      - reports/eval/collision_avoidance_fixed_episodes.csv
      - reports/eval/collision_avoidance_rl_episodes.csv
      - reports/rl/cart_pendulum_curve.csv
      - reports/rl/collision_avoidance_curve.csv
      - reports/eval/cart_pendulum_fixed_steps.parquet
      - reports/eval/cart_pendulum_rl_steps.parquet
      - reports/eval/collision_avoidance_fixed_steps.parquet
      - reports/eval/collision_avoidance_rl_steps.parquet
      - data/episode_sets/test/collision_avoidance.json
      - reports/ablations/collision_avoidance_episodes.csv
      - reports/eval/cart_pendulum_baselines_episodes.csv
      - reports/eval/collision_avoidance_baselines_episodes.csv
    params:
      - collision_avoidance
      - mpc.horizon_max
      - mpc.collision_avoidance.solver
      - mpc.collision_avoidance.starts
      - value_function.structure
      - value_function.fit_mode
      - value_function.polyak
      - value_function.violation
      - value_function.lower_bound
      - learner
      - sac.total_steps
      - statistics
    outs:
      - reports/figures:
          cache: false
          persist: true
      - reports/timings/figures.json:
          cache: false
          persist: true

  report:
    cmd: python -m ahmpc.stages.report
    deps:
      - src/ahmpc/__init__.py
      - src/ahmpc/analysis/__init__.py
      - src/ahmpc/analysis/intervals.py
      - src/ahmpc/analysis/markdown.py
      - src/ahmpc/analysis/metrics.py
      - src/ahmpc/analysis/report.py
      - src/ahmpc/analysis/rliable_import.py
      - src/ahmpc/analysis/statistics.py
      - src/ahmpc/config.py
      - src/ahmpc/errors.py
      - src/ahmpc/registration.py
      - src/ahmpc/rollout/__init__.py
      - src/ahmpc/rollout/records.py
      - src/ahmpc/runtime/__init__.py
      - src/ahmpc/runtime/cli.py
      - src/ahmpc/runtime/files.py
      - src/ahmpc/runtime/pool.py
      - src/ahmpc/runtime/signals.py
      - src/ahmpc/stages/__init__.py
      - src/ahmpc/stages/report.py
      - src/ahmpc/supervise.py
      - src/ahmpc/tally.py
      - reports/eval/cart_pendulum_fixed_episodes.csv
      - reports/eval/cart_pendulum_rl_episodes.csv
      - reports/eval/collision_avoidance_fixed_episodes.csv
      - reports/eval/collision_avoidance_rl_episodes.csv
      - reports/rl/cart_pendulum_curve.csv
      - reports/rl/collision_avoidance_curve.csv
      - reports/eval/cart_pendulum_baselines_episodes.csv
      - reports/eval/collision_avoidance_baselines_episodes.csv
      - reports/eval/cart_pendulum_headroom_episodes.csv
      - reports/eval/collision_avoidance_headroom_episodes.csv
      - reports/headroom
      - reports/timings/make_episode_sets.json
      - reports/timings/collect_fixed_horizon_cart_pendulum.json
      - reports/timings/collect_fixed_horizon_collision_avoidance.json
      - reports/timings/evaluate_fixed_horizons_cart_pendulum.json
      - reports/timings/evaluate_fixed_horizons_collision_avoidance.json
      - reports/timings/train_horizon_policy.json
      - reports/timings/evaluate_horizon_policy.json
      - reports/timings/notebooks.json
      - reports/timings/figures.json
      - reports/timings/ablations.json
      - reports/timings/train_supervised_predictor.json
      - reports/timings/evaluate_baselines.json
      - reports/timings/evaluate_headroom.json
      - reports/ablations/collision_avoidance_episodes.csv
      - reports/bench
      - reports/rl/cart_pendulum_training.json
      - reports/rl/collision_avoidance_training.json
      - reports/eval/cart_pendulum_rl_steps.parquet
      - reports/eval/collision_avoidance_rl_steps.parquet
      - reports/ablations/cart_pendulum_learner_episodes.csv
      - reports/ablations/collision_avoidance_learner_episodes.csv
      - reports/ablations/cart_pendulum_learner_recipe.json
      - reports/ablations/collision_avoidance_learner_recipe.json
    params:
      - statistics
      - horizon_policy.cart_pendulum.lambda_N
      - horizon_policy.collision_avoidance.lambda_N
      - collision_avoidance.vf_features
      - collision_avoidance.vf_anchor
      - mpc.collision_avoidance.solver
      - mpc.collision_avoidance.starts
      - value_function.structure
      - value_function.fit_mode
      - value_function.polyak
      - value_function.violation
      - value_function.lower_bound
      - ablations.steps
      - ablations.episode_set
      - learner
      - sac.total_steps
    outs:
      - reports/results.md:
          cache: false
          persist: true
    metrics:
      - reports/metrics.json:
          cache: false
