# The base recipe: HER-paper DDPG hyperparameters. Every task recipe names it as `base`.
# `goalmap keys` lists every key with its documentation.
seed: 0
env:
  task: FetchReach-v4
policy:
  num_cells: [256, 256, 256]
  lr_actor: 0.001
  lr_critic: 0.001
  gamma: 0.98
  tau: 0.05
  action_l2: 1.0
  noise_std: 0.2
  random_eps: 0.3
  batch_size: 256
  frames_per_batch: 100
  updates_per_batch: 40
  buffer_size: 200000
  her_ratio: 0.8
  her_strategy: future
  eval_every_frames: 1000
  eval_episodes: 20
  goal_pairs_episodes: 200
distance:
  num_cells: [64, 64]
  output: separable
  lr: 0.001
  steps: 3000
  batch_size: 512
planner:
  population: 256
  elites: 32
  iterations: 10
  time_budget_s: 0.05
  tolerance: 0.001
  refusal: true
  refusal_threshold: 0.0   # 0: calibrated from the demonstrations (margin x largest planned distance, at least the floor)
  refusal_margin: 2.0
  refusal_floor: 0.15
evaluation:
  episodes: 100
logger:
  backend: csv
