# The study as a DAG. Each stage lists exactly the params sections and source it reads.
# dvc runs stages one after another; stages with heavy work use both cores internally.
stages:
  make_test_sets:
    cmd: python -m ahmpc.stages.make_test_sets
    deps:
      - src/ahmpc/stages/make_test_sets.py
      - src/ahmpc/evaluation/test_set.py
      - src/ahmpc/envs
      - src/ahmpc/seeding.py
    params:
      - cart_pendulum
      - collision_avoidance
      - test
      - mpc.horizon_max
    outs:
      - data/test_sets:
          cache: false

  collect_fixed_horizon:
    matrix:
      system: [cart_pendulum, collision_avoidance]
    cmd: python -m ahmpc.stages.collect_fixed_horizon --system ${item.system}
    deps:
      - src/ahmpc/stages/collect_fixed_horizon.py
      - src/ahmpc/collect.py
      - src/ahmpc/envs
      - src/ahmpc/mpc
      - src/ahmpc/systems
      - src/ahmpc/value_function.py
      - src/ahmpc/seeding.py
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
      - src/ahmpc/stages/evaluate_fixed_horizons.py
      - src/ahmpc/evaluation/rollout.py
      - src/ahmpc/evaluation/jobs.py
      - src/ahmpc/agents
      - src/ahmpc/envs
      - src/ahmpc/mpc
      - src/ahmpc/systems
      - src/ahmpc/logging
      - data/test_sets/${item.system}.json
      - data/fixed/${item.system}
    params:
      - ${item.system}
      - mpc
      - horizon_policy.${item.system}
      - collect.horizons
      - evaluation
    outs:
      - data/eval/${item.system}/fixed_steps.parquet
      - data/recordings/${item.system}/fixed
      - reports/eval/${item.system}_fixed_episodes.csv:
          cache: false
      - reports/timings/evaluate_fixed_horizons_${item.system}.json:
          cache: false
