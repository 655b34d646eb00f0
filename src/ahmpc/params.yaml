# Every number of the study. Loaded strictly by ahmpc.config (unknown/missing keys fail).
# Units in comments; symbols as in the paper in brackets.

cart_pendulum:
  m: 0.2            # kg, pole mass [m]
  M: 0.8            # kg, total mass of cart and pole [M]
  l: 0.25           # m, half length of the pole [l]
  g: 9.81           # m/s^2
  dt: 0.04          # s, control interval
  max_steps: 100    # steps per episode [t_max]
  plant_substeps: 10  # RK4 substeps of the plant per dt (the MPC uses 1)
  u_max: 5.0        # N, |u| <= u_max
  eta_max: 1.5      # m, |eta| <= eta_max
  beta_max: 1.5707963267948966  # rad, |beta| <= beta_max (90 deg)
  position_weight: 10.0  # weight of (eta - eta_r)^2
  input_weight: 0.1      # weight of u^2
  reference_low: -1.0    # m, eta_r ~ U(low, high)
  reference_high: 1.0
  reference_period: 40   # steps between reference switches
  # half-widths of the uniform initial-state box around the upright rest at eta = 0
  init_eta: 0.5     # m
  init_v: 0.5       # m/s
  init_beta: 0.3    # rad
  init_omega: 0.5   # rad/s

collision_avoidance:
  dt: 0.1           # s
  max_steps: 150
  plant_substeps: 4
  us_max: 5.0       # m/s, 0 <= u_s <= us_max
  uw_max: 4.0       # rad/s, |u_w| <= uw_max
  ref_heading_max_deg: 45.0   # theta_r ~ U(-max, max)
  ref_length_min: 60          # steps, length ~ randint(min, max)
  ref_length_max: 100
  ref_step: 0.3               # m per step along the reference
  goal_tolerance: 0.5         # m
  n_obstacles: 3
  obstacle_radius_min: 0.5    # m
  obstacle_radius_max: 1.0    # m
  obstacle_clearance: 1.75    # centres farther than this times r from start and goal
  bias_xy_min: 0.5            # m, |b_x|, |b_y| ~ U(min, max)
  bias_xy_max: 2.0
  bias_r_min: 0.01            # m, |b_r| ~ U(min, max)
  bias_r_max: 0.1
  bias_distance_scale: 12.0   # m, error grows as min(d / scale, 1)
  bias_mode: episode          # episode: bias drawn once per episode [authors' code]; step: redrawn every step [paper text]
  soft_radius_factor: 1.5     # soft constraint dist >= factor * r_hat
  slack_weight: 1000.0        # cost per metre of slack
  # value-function input z(x, p), a function of the MPC's terminal state and stage parameter
  # (ahmpc.systems.collision_avoidance.features), with tau the step's reference point, which
  # the stage cost measures against, and g the goal:
  #   goal           = [px, py, theta, gx, gy] (the paper's z = [x, p])
  #   reference      = [px - tx, py - ty, theta, gx - tx, gy - ty]
  #   reference_time = reference + [time-to-go of the reference |g - tau| / ref_step * dt (s)]
  #   heading        = [px - tx, py - ty, gx - tx, gy - ty, cos e, sin e], e = heading error to the goal
  # reference by the selection rule on validation: against goal as the default, +213.6 [101.7, 348.8]
  # per (horizon, episode); the stage ablations scores every variant against it (docs/design_choices.md)
  vf_features: reference
  vf_anchor: reference        # none: a free linear term; reference: the value function's fit has no linear term in the
                              # position relative to the reference point (smallest there, ahmpc.value_function.fit_quadratic);
                              # reference by the selection rule on validation (ablation against none, with lower_bound zero:
                              # +21.52 [12.92, 31.33], whole replicates [1.12, 48.01]; docs/design_choices.md)

mpc:
  gamma: 0.97             # discount [gamma]
  horizon_max: 50         # [N_max]
  cart_pendulum:
    solver: fatrop        # fatrop | ipopt
    # none: on the validation episodes an IPOPT fallback rescued none of 1,595 failed steps and changed
    # no episode total, at 3.3x the CPU time of N = 5-15 (docs/design_choices.md)
    fallback: none        # fatrop | ipopt | none: a second solver after the primary's failure
    input_change_weight: 0.0   # [D]
    # 200: 30 gave every fixed-horizon and switching validation step the same outcome at 42 % less time in failed
    # solves, but changed an iterative-deepening episode (docs/design_choices.md)
    max_iter: 200
    tol: 1.0e-6
    jit: true             # compiled NLP functions (gcc, cached per machine: `make compile`; docs/performance.md): one
    #                       library per system for every horizon and both solvers (53 s for both, empty cache)
    starts: 1             # initial guesses per solve: warm start, then the system's guesses, then cold (docs/design_choices.md)
    starts_mode: stall    # always | stall (extra starts only after a failed solve or a stall: u0 ~ 0)
    stall_tol: 1.0e-3     # stall: |u0_i| <= stall_tol * max(|u_lb_i|, |u_ub_i|) for the system's stall inputs (unicycle: speed)
    # wall-time limit of one IPOPT solve (IPOPT's max_wall_time; reaching it is a failed solve), far above the
    # slowest solve (milliseconds to a fraction of a second); fatrop has no time option: a solve of either still
    # running at twice the limit ends its job, and the stage stops with one line (ahmpc.mpc.buffered)
    max_wall_time_s: 60.0
  collision_avoidance:
    solver: fatrop        # on the VM 2.9 / 8.2 / 16.2 ms at N = 10 / 30 / 50 against warm IPOPT 7.5 / 12.5 / 19.7 ms (docs/performance.md)
    fallback: ipopt
    input_change_weight: 0.0
    max_iter: 300
    tol: 1.0e-6
    jit: true
    # warm start, then the detours left and right of the blocking obstacle after a stall (speed 0):
    # on the validation set (stage ablations, no value function) a single start costs 295.3
    # [50.7, 583.4] more per episode and misses 4 of 80 goals; the cold start (starts: 4) never
    # won on its own 10 episodes (docs/design_choices.md)
    starts: 3
    starts_mode: stall
    stall_tol: 1.0e-3
    max_wall_time_s: 60.0

value_function:
  n_step: 32            # Bellman bootstrap length [n]
  refit_every: 1000     # steps between refits [K]
  iterations: 3         # fitted-value-iteration sweeps per refit
  ridge: 1.0e-6         # Tikhonov weight on normalised coefficients
  min_samples: 200      # no fit before this many transitions
  solver: CLARABEL      # cvxpy solver for the PSD-constrained least squares
  structure: diagonal   # full: P with every cross term; diagonal: P diagonal (the authors' variant);
                        # diagonal by the selection rule on validation with 3 collection replicates
                        # (unicycle, against full: +191.4 [69.2, 356.3]; docs/design_choices.md)
  fit_mode: joint       # fixed-horizon collection: joint = refit every refit_every steps and used as the
                        # MPC's terminal cost from then on; offline = collected without value function, one fit at the end
  polyak: 0.5           # a refit moves theta this fraction of the way to the new fit (1: replacement; RL and joint collection);
                        # 0.5 by the selection rule on validation (unicycle ablation against 1.0; docs/design_choices.md)
  violation: none       # target after a violation: none = no continuation; penalty = the horizon env's
                        # constraint cost lambda_C (t_max - t) as terminal value (horizon_policy.<system>.lambda_C)
  lower_bound: zero     # none: the fit is free off the data; zero: V(z) >= 0 for every z, as a cost-to-go of
                        # nonnegative stage costs is ([[P, q/2], [q'/2, c]] PSD; ahmpc.value_function.fit_quadratic);
                        # zero by the selection rule on validation (unicycle ablation against none: +10.33 [1.66, 22.48],
                        # whole replicates [-22.6, 43.6]; docs/design_choices.md)

collect:
  horizons: [5, 10, 15, 20, 25, 30, 35, 40, 45, 50]
  steps: 15000          # closed-loop steps of data per horizon
  seed: 1000            # root seed of data collection (disjoint from test.seed)
  replicates: 3         # independent collections per horizon, each evaluated (replicate 0: seed itself)
  workers: 2            # processes (one thread each)

horizon_policy:
  cart_pendulum:
    lambda_N: 3.0e-3    # computation weight [lambda_N]
    lambda_C: 10.0      # constraint weight [lambda_C]
    reward_scale: 0.6   # reward = -reward_scale * R
  collision_avoidance:
    lambda_N: 1.0e-3
    lambda_C: 2.0
    reward_scale: 0.3

sac:
  seeds: [0, 1, 2, 3, 4]
  total_steps: 30000     # paper scale
  eval_every: 2000      # steps between test-set evaluations (training curve)
  learning_rate: 3.0e-4
  batch_size: 256
  buffer_size: 100000
  tau: 0.005
  gamma: 0.97
  learning_starts: 256
  policy_layers: [32, 32]
  critic_layers: [256, 256]
  workers: 2
  backend: sbx          # sb3 (torch) | sbx (JAX, ahmpc.agents.sac): sbx's gradient step is 1.8-2.6x faster (bench_sac, docs/performance.md). RL results differ by backend
  device: auto          # auto | cpu | cuda: auto takes the GPU when the backend sees one

# PPO of the categorical horizon policy (learner.action: grid; ahmpc.agents.ppo), stable-baselines3's
# defaults; learning rate, discount, layers, seeds, steps and checkpoints as sac (policy_layers: the
# policy, critic_layers: the value network)
ppo:
  n_steps: 2048         # environment steps per rollout, one update each
  batch_size: 64
  n_epochs: 10
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0

# How the horizon policy is learned and acts (ahmpc.config.LearnerConfig, ahmpc.train); the options
# are scored on the validation set by the stage learner_ablations (ablations.learner_*)
learner:
  checkpoint: validation  # validation: keep the checkpoint of the best validation mean (every sac.eval_every
                          # steps, step 0 included); last: the final one
  action: absolute        # absolute: a in [-1, 1] -> N in [1, N_max] (paper eq. 9); residual: N = clip(N* + round(delta a), 1, N_max);
                          # grid: a categorical choice among collect.horizons, learned by PPO (section ppo)
  delta: 10.0             # residual: horizons per unit action
  hold: 1                 # steps a chosen horizon is kept (one decision every hold steps)
  change_penalty: 0.0     # training reward only: cost per unit |N_t - N_(t-1)|
  previous_N: false       # N_(t-1) / N_max in the observation
  observations: []        # any of time, predicted_cost, terminal_value, decrease_margin, obstacles (collision avoidance)
  margin_alpha: 0.5       # decrease factor of the decrease_margin observation
  normalize: false        # running observation and reward normalisation (VecNormalize)
  value_function: joint   # joint: refitted under the agent every value_function.refit_every steps; frozen: the N* collection's
                          # (seed s: collection replicate s mod collect.replicates)
  buffer: keep            # joint: keep every transition, or prune those made under an older value function
  recipe: screened        # what train/evaluate_horizon_policy use: screened: these options overridden by
                          # reports/ablations/<system>_learner_recipe.json (chosen on validation by
                          # learner_ablations); defaults: these options as they are

# The stored episode sets (stage make_episode_sets), each from its own seed stream
# (docs/protocol.md: which set decides what). validation: every design choice, tuning and the
# choice of "the best fixed horizon"; test: the paper's 10 episodes, for the table against the
# paper; evaluation: the study's own conclusions.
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
  rerun: true           # rerun recordings of the test-set episodes (not of validation/evaluation: disk)

# Design choices of the unicycle MPC, scored on the `episode_set` episodes (stage `ablations`),
# one option varied at a time from the defaults above: the NLP solver and its starts (no value function) and
# the value-function design (each value function learned from `steps` closed-loop steps at
# that horizon, as in collect_fixed_horizon).
ablations:
  horizons: [5, 10, 20, 30]
  steps: 5000
  replicates: 3         # value functions per (variant, horizon), each from its own collection seed (as collect.replicates)
  episode_set: validation
  solvers: [fatrop, ipopt]                                    # mpc.collision_avoidance.solver
  starts: [3, 1]                                              # mpc.collision_avoidance.starts
  vf_features: [goal, reference, reference_time, heading]     # collision_avoidance.vf_features
  vf_anchor: [none, reference]                                # collision_avoidance.vf_anchor
  structure: [full, diagonal]                                 # value_function.structure
  fit_mode: [joint, offline]                                  # value_function.fit_mode
  polyak: [1.0, 0.5]                                          # value_function.polyak
  violation: [none, penalty]                                  # value_function.violation
  lower_bound: [none, zero]                                   # value_function.lower_bound
# The learner's options (stage learner_ablations, both systems): each variant, varied alone from
# the defaults, trains one SAC run per learner_seeds and is scored by its kept checkpoint's
# episodes of episode_set (replicate = seed: paired by seed and episode)
  learner_seeds: [0, 1, 2]
  learner_checkpoint: [validation, last]                      # learner.checkpoint
  learner_action: [absolute, residual, grid]                  # learner.action
  learner_hold: [1, 10]                                       # learner.hold
  learner_change_penalty: [0.0, 0.01]                         # learner.change_penalty
  learner_previous_N: [false, true]                           # learner.previous_N
  learner_observations: [[], [time, predicted_cost, terminal_value, decrease_margin, obstacles]]  # learner.observations
  learner_normalize: [false, true]                            # learner.normalize
  learner_value_function: [joint, frozen]                     # learner.value_function
  learner_buffer: [keep, prune]                               # learner.buffer
  learner_total_steps: [30000, 100000]                        # sac.total_steps

# Where the jobs of a stage run; never changes a result (docs/cluster.md).
workers:
  backend: process  # process: local pool of collect.workers / sac.workers processes; ray: Ray tasks at RAY_ADDRESS or a local Ray

# The bootstrap of every interval of the report (ahmpc.analysis.intervals, rliable):
# stratified over (replicate or seed) x episode, percentile intervals
statistics:
  seed: 20260101
  reps: 10000
  confidence: 0.95

# The horizon policies of related work (stages train_supervised_predictor, evaluate_baselines),
# each run with the value function of every collection replicate
baselines:
  iterative_deepening:  # Krener (IFAC 2018)
    horizons: [5, 10, 15, 20, 25, 30, 35, 40, 45, 50]
    alpha: 0.5
    vf_horizons: [10, 30, 50]   # candidates for its value function, chosen on the validation set
  supervised:           # Gardezi and Hasan (IEEE Access 2018)
    horizons: [5, 10, 15, 20, 25, 30, 35, 40, 45, 50]
    tol: 0.02           # label: smallest N with |u0_N - u0_50| <= tol (inf-norm, scaled by the input range)
    episodes: 20        # labelling episodes (own stream, not one of the stored sets)
    seed: 20210505
    hidden: [32, 32]
    max_iter: 2000

# What a horizon policy could gain without learning (stage evaluate_headroom), beside the
# per-episode oracle: every fixed horizon of collect.horizons with the value function of every
# collection horizon (validation; the best pair is scored on the test and evaluation sets), and
# rollout policy improvement over the best fixed horizon N* (privileged: it simulates the plant)
headroom:
  rollout:
    horizons: [5, 10, 15, 20, 25, 30, 35, 40, 45, 50]
    hold: 10            # steps a chosen horizon is kept; simulated steps per episode ~ (|horizons| - 1) T^2 / (2 hold)
    sets: [evaluation]
