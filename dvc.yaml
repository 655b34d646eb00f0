# The study as a DAG. Each stage lists exactly the params sections and source it reads
# (the source deps are the import closure of its module: tests/test_dvc_deps.py checks them).
# dvc runs stages one after another; stages with heavy work use both cores internally.
stages:
  make_episode_sets:
    cmd: python -m ahmpc.stages.make_episode_sets
    deps:
      - src/ahmpc/__init__.py
      - src/ahmpc/config.py
      - src/ahmpc/envs
      - src/ahmpc/evaluation/records.py
      - src/ahmpc/evaluation/test_set.py
      - src/ahmpc/logging/__init__.py
      - src/ahmpc/logging/scene.py
      - src/ahmpc/mpc
      - src/ahmpc/registration.py
      - src/ahmpc/seeding.py
      - src/ahmpc/stages/__init__.py
      - src/ahmpc/stages/common.py
      - src/ahmpc/stages/make_episode_sets.py
      - src/ahmpc/systems
      - src/ahmpc/value_function.py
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
      - reports/timings/make_episode_sets.json:
          cache: false

  collect_fixed_horizon:
    matrix:
      system: [cart_pendulum, collision_avoidance]
    cmd: python -m ahmpc.stages.collect_fixed_horizon --system ${item.system}
    deps:
      - src/ahmpc/__init__.py
      - src/ahmpc/agents/__init__.py
      - src/ahmpc/agents/sac.py
      - src/ahmpc/collect.py
      - src/ahmpc/config.py
      - src/ahmpc/envs
      - src/ahmpc/evaluation/records.py
      - src/ahmpc/evaluation/runner.py
      - src/ahmpc/logging/__init__.py
      - src/ahmpc/logging/scene.py
      - src/ahmpc/mpc
      - src/ahmpc/registration.py
      - src/ahmpc/seeding.py
      - src/ahmpc/stages/__init__.py
      - src/ahmpc/stages/collect_fixed_horizon.py
      - src/ahmpc/stages/common.py
      - src/ahmpc/systems
      - src/ahmpc/value_function.py
    params:
      - ${item.system}
      - mpc
      - value_function
      - collect
    outs:
      - data/fixed/${item.system}
      - reports/fixed/${item.system}_collection.csv:
          cache: false
      - reports/timings/collect_fixed_horizon_${item.system}.json:
          cache: false

  evaluate_fixed_horizons:
    matrix:
      system: [cart_pendulum, collision_avoidance]
    cmd: python -m ahmpc.stages.evaluate_fixed_horizons --system ${item.system}
    deps:
      - src/ahmpc/__init__.py
      - src/ahmpc/agents
      - src/ahmpc/config.py
      - src/ahmpc/envs
      - src/ahmpc/evaluation/jobs.py
      - src/ahmpc/evaluation/records.py
      - src/ahmpc/evaluation/rollout.py
      - src/ahmpc/evaluation/runner.py
      - src/ahmpc/evaluation/test_set.py
      - src/ahmpc/logging
      - src/ahmpc/mpc
      - src/ahmpc/registration.py
      - src/ahmpc/seeding.py
      - src/ahmpc/stages/__init__.py
      - src/ahmpc/stages/common.py
      - src/ahmpc/stages/evaluate_fixed_horizons.py
      - src/ahmpc/stages/inputs.py
      - src/ahmpc/systems
      - src/ahmpc/value_function.py
      - data/episode_sets/test/${item.system}.json
      - data/fixed/${item.system}
    params:
      - ${item.system}
      - mpc
      - horizon_policy.${item.system}
      - collect.horizons
      - recordings
    outs:
      - data/eval/${item.system}/fixed_steps.parquet
      - data/recordings/${item.system}/fixed
      - reports/eval/${item.system}_fixed_episodes.csv:
          cache: false
      - reports/timings/evaluate_fixed_horizons_${item.system}.json:
          cache: false

  ablations:
    cmd: python -m ahmpc.stages.ablations
    deps:
      - src/ahmpc/__init__.py
      - src/ahmpc/agents
      - src/ahmpc/collect.py
      - src/ahmpc/config.py
      - src/ahmpc/envs
      - src/ahmpc/evaluation/jobs.py
      - src/ahmpc/evaluation/records.py
      - src/ahmpc/evaluation/rollout.py
      - src/ahmpc/evaluation/runner.py
      - src/ahmpc/evaluation/test_set.py
      - src/ahmpc/logging
      - src/ahmpc/mpc
      - src/ahmpc/registration.py
      - src/ahmpc/seeding.py
      - src/ahmpc/stages/__init__.py
      - src/ahmpc/stages/ablations.py
      - src/ahmpc/stages/common.py
      - src/ahmpc/stages/inputs.py
      - src/ahmpc/systems
      - src/ahmpc/value_function.py
      - data/episode_sets
    params:
      - collision_avoidance
      - mpc
      - value_function
      - collect
      - horizon_policy
      - ablations
    outs:
      - data/ablations/collision_avoidance
      - reports/ablations/collision_avoidance_episodes.csv:
          cache: false
      - reports/timings/ablations.json:
          cache: false

  train_horizon_policy:
    # one stage for both systems: its 6 runs share both cores (see the stage docstring)
    cmd: python -m ahmpc.stages.train_horizon_policy
    deps:
      - src/ahmpc/__init__.py
      - src/ahmpc/agents
      - src/ahmpc/config.py
      - src/ahmpc/envs
      - src/ahmpc/evaluation/records.py
      - src/ahmpc/evaluation/rollout.py
      - src/ahmpc/evaluation/runner.py
      - src/ahmpc/evaluation/test_set.py
      - src/ahmpc/logging
      - src/ahmpc/mpc
      - src/ahmpc/registration.py
      - src/ahmpc/seeding.py
      - src/ahmpc/stages/__init__.py
      - src/ahmpc/stages/common.py
      - src/ahmpc/stages/inputs.py
      - src/ahmpc/stages/train_horizon_policy.py
      - src/ahmpc/systems
      - src/ahmpc/train.py
      - src/ahmpc/value_function.py
      - data/episode_sets
    params:
      - cart_pendulum
      - collision_avoidance
      - mpc
      - value_function
      - horizon_policy
      - sac
    outs:
      - data/rl/cart_pendulum
      - data/rl/collision_avoidance
      - reports/rl:
          cache: false
      - reports/timings/train_horizon_policy.json:
          cache: false

  evaluate_horizon_policy:
    cmd: python -m ahmpc.stages.evaluate_horizon_policy
    deps:
      - src/ahmpc/__init__.py
      - src/ahmpc/agents
      - src/ahmpc/config.py
      - src/ahmpc/envs
      - src/ahmpc/evaluation/jobs.py
      - src/ahmpc/evaluation/records.py
      - src/ahmpc/evaluation/rollout.py
      - src/ahmpc/evaluation/runner.py
      - src/ahmpc/evaluation/test_set.py
      - src/ahmpc/logging
      - src/ahmpc/mpc
      - src/ahmpc/registration.py
      - src/ahmpc/seeding.py
      - src/ahmpc/stages/__init__.py
      - src/ahmpc/stages/common.py
      - src/ahmpc/stages/evaluate_horizon_policy.py
      - src/ahmpc/stages/inputs.py
      - src/ahmpc/systems
      - src/ahmpc/value_function.py
      - data/episode_sets
      - data/rl/cart_pendulum
      - data/rl/collision_avoidance
    params:
      - cart_pendulum
      - collision_avoidance
      - mpc
      - horizon_policy
      - sac.seeds
      - recordings
    outs:
      - data/eval/cart_pendulum/rl_steps.parquet
      - data/eval/collision_avoidance/rl_steps.parquet
      - data/recordings/cart_pendulum/rl
      - data/recordings/collision_avoidance/rl
      - reports/eval/cart_pendulum_rl_episodes.csv:
          cache: false
      - reports/eval/collision_avoidance_rl_episodes.csv:
          cache: false
      - reports/timings/evaluate_horizon_policy.json:
          cache: false

  notebooks:
    # executes the analysis notebooks headlessly; they read pipeline outputs only
    cmd: python -m ahmpc.stages.notebooks
    deps:
      - src/ahmpc/__init__.py
      - src/ahmpc/config.py
      - src/ahmpc/evaluation/records.py
      - src/ahmpc/registration.py
      - src/ahmpc/stages/__init__.py
      - src/ahmpc/stages/common.py
      - src/ahmpc/stages/notebooks.py
      - src/ahmpc/value_function.py
      - notebooks/vf_ablation.py
      - notebooks/learned_horizon.py
      - reports/eval/cart_pendulum_fixed_episodes.csv
      - reports/eval/cart_pendulum_rl_episodes.csv
      - reports/eval/collision_avoidance_fixed_episodes.csv
      - reports/eval/collision_avoidance_rl_episodes.csv
      - data/eval/cart_pendulum/fixed_steps.parquet
      - data/eval/cart_pendulum/rl_steps.parquet
      - data/eval/collision_avoidance/fixed_steps.parquet
      - data/eval/collision_avoidance/rl_steps.parquet
      - data/fixed/cart_pendulum
      - data/fixed/collision_avoidance
      - data/rl/cart_pendulum
      - data/rl/collision_avoidance
    params:
      - cart_pendulum.reference_period
      - mpc.horizon_max
    outs:
      - reports/notebooks:
          cache: false
      - reports/timings/notebooks.json:
          cache: false

  figures:
    cmd: python -m ahmpc.stages.figures
    deps:
      - src/ahmpc/__init__.py
      - src/ahmpc/config.py
      - src/ahmpc/envs
      - src/ahmpc/evaluation/figures.py
      - src/ahmpc/evaluation/markdown.py
      - src/ahmpc/evaluation/metrics.py
      - src/ahmpc/evaluation/records.py
      - src/ahmpc/evaluation/report.py
      - src/ahmpc/evaluation/statistics.py
      - src/ahmpc/evaluation/test_set.py
      - src/ahmpc/logging/__init__.py
      - src/ahmpc/logging/scene.py
      - src/ahmpc/mpc
      - src/ahmpc/registration.py
      - src/ahmpc/seeding.py
      - src/ahmpc/stages/__init__.py
      - src/ahmpc/stages/common.py
      - src/ahmpc/stages/figures.py
      - src/ahmpc/systems
      - src/ahmpc/value_function.py
      - reports/eval/cart_pendulum_fixed_episodes.csv
      - reports/eval/cart_pendulum_rl_episodes.csv
      - reports/eval/collision_avoidance_fixed_episodes.csv
      - reports/eval/collision_avoidance_rl_episodes.csv
      - reports/rl/cart_pendulum_curve.csv
      - reports/rl/collision_avoidance_curve.csv
      - data/eval/cart_pendulum/fixed_steps.parquet
      - data/eval/cart_pendulum/rl_steps.parquet
      - data/eval/collision_avoidance/fixed_steps.parquet
      - data/eval/collision_avoidance/rl_steps.parquet
      - data/episode_sets/test/collision_avoidance.json
      - reports/ablations/collision_avoidance_episodes.csv
    params:
      - collision_avoidance
      - mpc.horizon_max
      - mpc.collision_avoidance.solver
    outs:
      - reports/figures:
          cache: false
      - reports/timings/figures.json:
          cache: false

  report:
    cmd: python -m ahmpc.stages.report
    deps:
      - src/ahmpc/__init__.py
      - src/ahmpc/config.py
      - src/ahmpc/evaluation/markdown.py
      - src/ahmpc/evaluation/metrics.py
      - src/ahmpc/evaluation/records.py
      - src/ahmpc/evaluation/report.py
      - src/ahmpc/evaluation/statistics.py
      - src/ahmpc/registration.py
      - src/ahmpc/stages/__init__.py
      - src/ahmpc/stages/common.py
      - src/ahmpc/stages/report.py
      - reports/eval/cart_pendulum_fixed_episodes.csv
      - reports/eval/cart_pendulum_rl_episodes.csv
      - reports/eval/collision_avoidance_fixed_episodes.csv
      - reports/eval/collision_avoidance_rl_episodes.csv
      - reports/rl/cart_pendulum_curve.csv
      - reports/rl/collision_avoidance_curve.csv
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
      - reports/ablations/collision_avoidance_episodes.csv
      - reports/bench/mpc.json
    params:
      - horizon_policy.cart_pendulum.lambda_N
      - horizon_policy.collision_avoidance.lambda_N
      - collision_avoidance.vf_features
      - mpc.collision_avoidance.solver
      - ablations.steps
    outs:
      - reports/results.md:
          cache: false
    metrics:
      - reports/metrics.json:
          cache: false
