# params.yaml of the validation run that chose value_function.lower_bound: zero (docs/design_choices.md);
# every value as it ran, comments dropped. Not loaded by the pipeline.

cart_pendulum:
  m: 0.2
  M: 0.8
  l: 0.25
  g: 9.81
  dt: 0.04
  max_steps: 100
  plant_substeps: 10
  u_max: 5.0
  eta_max: 1.5
  beta_max: 1.5707963267948966
  position_weight: 10.0
  input_weight: 0.1
  reference_low: -1.0
  reference_high: 1.0
  reference_period: 40
  init_eta: 0.5
  init_v: 0.5
  init_beta: 0.3
  init_omega: 0.5

collision_avoidance:
  dt: 0.1
  max_steps: 150
  plant_substeps: 4
  us_max: 5.0
  uw_max: 4.0
  ref_heading_max_deg: 45.0
  ref_length_min: 60
  ref_length_max: 100
  ref_step: 0.3
  goal_tolerance: 0.5
  n_obstacles: 3
  obstacle_radius_min: 0.5
  obstacle_radius_max: 1.0
  obstacle_clearance: 1.75
  bias_xy_min: 0.5
  bias_xy_max: 2.0
  bias_r_min: 0.01
  bias_r_max: 0.1
  bias_distance_scale: 12.0
  bias_mode: episode
  soft_radius_factor: 1.5
  slack_weight: 1000.0
  vf_features: reference
  vf_anchor: none

mpc:
  gamma: 0.97
  horizon_max: 50
  cart_pendulum:
    solver: fatrop
    fallback: ipopt
    input_change_weight: 0.0
    max_iter: 200
    tol: 1.0e-6
    jit: true
    jit_scheme: horizon
    starts: 1
    starts_mode: stall
    stall_tol: 1.0e-3
  collision_avoidance:
    solver: fatrop
    fallback: ipopt
    input_change_weight: 0.0
    max_iter: 300
    tol: 1.0e-6
    jit: true
    jit_scheme: horizon
    starts: 3
    starts_mode: stall
    stall_tol: 1.0e-3

value_function:
  n_step: 32
  refit_every: 1000
  iterations: 3
  ridge: 1.0e-6
  min_samples: 200
  solver: CLARABEL
  structure: diagonal
  fit_mode: joint
  polyak: 0.5
  violation: none
  lower_bound: none

collect:
  horizons: [5, 10, 15, 20, 25, 30, 35, 40, 45, 50]
  steps: 15000
  seed: 1000
  replicates: 3
  workers: 2

horizon_policy:
  cart_pendulum:
    lambda_N: 3.0e-3
    lambda_C: 10.0
    reward_scale: 0.6
  collision_avoidance:
    lambda_N: 1.0e-3
    lambda_C: 2.0
    reward_scale: 0.3

sac:
  seeds: [0, 1, 2, 3, 4]
  total_steps: 30000
  eval_every: 2000
  learning_rate: 3.0e-4
  batch_size: 256
  buffer_size: 100000
  tau: 0.005
  gamma: 0.97
  learning_starts: 256
  policy_layers: [32, 32]
  critic_layers: [256, 256]
  workers: 2
  backend: sb3
  device: auto

validation:
  episodes: 20
  seed: 20210202

test:
  episodes: 10
  seed: 20210101

evaluation:
  episodes: 50
  seed: 20210303

recordings:
  rerun: true

ablations:
  horizons: [5, 10, 20, 30]
  steps: 5000
  replicates: 3
  episode_set: validation
  solvers: [fatrop]
  starts: [3]
  vf_features: [reference]
  vf_anchor: [none]
  structure: [diagonal]
  fit_mode: [joint]
  polyak: [0.5]
  violation: [none]
  lower_bound: [none, zero]

workers:
  backend: process

statistics:
  seed: 20260101
  reps: 10000
  confidence: 0.95

baselines:
  iterative_deepening:
    horizons: [5, 10, 15, 20, 25, 30, 35, 40, 45, 50]
    alpha: 0.5
    vf_horizons: [10, 30, 50]
  supervised:
    horizons: [5, 10, 15, 20, 25, 30, 35, 40, 45, 50]
    tol: 0.02
    episodes: 20
    seed: 20210505
    hidden: [32, 32]
    max_iter: 2000
