# Overrides of params.yaml for the quick profile (`make quick`): every stage, tiny budgets.
collect:
  horizons: [5, 20]
  steps: 300
  replicates: 2
value_function:
  refit_every: 100
  min_samples: 50
ppo:
  n_steps: 100
  batch_size: 50
sac:
  seeds: [0, 1]
  total_steps: 300
  eval_every: 150
  learning_starts: 100
test:
  episodes: 2
ablations:
  horizons: [5]
  steps: 200
  replicates: 2
  learner_seeds: [0]
  learner_checkpoint: [validation, last]  # scored from the default runs: no training of its own
  learner_action: [absolute, residual, grid]
  learner_hold: [1]
  learner_change_penalty: [0.0]
  learner_previous_N: [false]
  learner_observations: [[]]
  learner_normalize: [false]
  learner_value_function: [joint]
  learner_buffer: [keep]
  learner_total_steps: [300]
mpc:  # CasADi's VM: the quick profile (CI) compiles nothing; tests/test_compiled.py checks both agree
  cart_pendulum:
    jit: false
  collision_avoidance:
    jit: false
validation:
  episodes: 2
evaluation:
  episodes: 2
statistics:
  reps: 200
baselines:
  iterative_deepening:
    horizons: [5, 20]
    vf_horizons: [20]   # one candidate (the choice itself is tested in tests/test_protocol.py)
  supervised:
    horizons: [5, 20]
    episodes: 1
    max_iter: 200
headroom:
  rollout:
    horizons: [5, 20]
