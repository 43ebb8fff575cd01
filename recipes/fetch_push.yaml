# FetchPush-v4: both cores collect (2 workers x 2 envs, one episode each per cycle), 40 updates
# of batch 1024 per cycle of 200 steps, the learner on both cores while the workers wait.
# Learning curves and the zoo's training: benchmarks/README.md.
base: base.yaml
env:
  task: FetchPush-v4
policy:
  # The zoo's policy by default; policy.source=train trains one here with these settings.
  source: zoo
collector:
  workers: 2
  envs_per_worker: 2
  frames_per_batch: 200
  total_frames: 700000
buffer:
  # Half of each batch from episodes in proportion to how far their block moved: the exploring
  # policy moves it in few episodes for a long time, and those are the ones HER learns pushing
  # from. With 3-step returns the median of 3 seeds reaches 0.5 and 0.8 in about half the env
  # steps of the same recipe without it (benchmarks/README.md, stage 2).
  motion_share: 0.5
  # (The zoo's policy was trained with TD(0) and uniform replay: its train_command says so.)
  # -[d > 5 cm] on every sampled transition, as the zoo's policies were trained (equal to the
  # env's own reward at its radius).
  reward: threshold
  batch_size: 1024
  size: 1000000
loss:
  # 3 steps of reward in each TD target: a reached goal's value travels back three steps per
  # update: the median of 3 seeds reaches 0.8 in a fifth fewer env steps than TD(0), and 0.9
  # within a budget in which TD(0)'s float32 median does not (benchmarks/README.md, stage 2).
  n_step: 3
optim:
  # bfloat16 hidden layers in the update where the CPU has amx_bf16, float32 elsewhere.
  precision: auto
evaluation:
  every_frames: 10000
  train_episodes: 50
  # Push ends a few cm from its goal, so the distance head needs many (g, g') pairs to average
  # that scatter out.
  goal_pairs_episodes: 1000
instructions:
  demonstrations: fetch_push_places.jsonl
