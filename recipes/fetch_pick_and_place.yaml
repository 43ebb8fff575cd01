# FetchPickAndPlace-v4: the FetchPush settings (2 workers x 2 envs, 40 updates of batch 1024 per 200
# steps, bfloat16 updates where the CPU has amx_bf16), and half of the training episodes start with
# the object held in the gripper (policy.grasped_start, the HER paper's curriculum for this task).
# Measured (benchmarks/results/pnp_grasp/, 100 episodes per evaluation), seeds 0/1/2: first >= 0.8
# at 240k/180k/220k, 0.99/0.96/0.95 at 500k (median of 3 first >= 0.8 at 220k), 1,591-1,883 s of
# training each on a 2-core Intel Xeon. Seed 0's policy is the zoo's (recorded 0.976 over 500).
# Without grasped starts (float32, 1M steps, seeds 0/1/2: pnp_batch1024/) the median of three
# peaked at 0.78 (940k), 0.77 at 1M, ~4,800-5,100 s of training each.
base: base.yaml
env:
  task: FetchPickAndPlace-v4
policy:
  # The zoo's policy by default (no policy training); policy.source=train trains one here.
  source: zoo
  grasped_start: 0.5
  update_precision: auto
  batch_size: 1024
  workers: 2
  envs_per_worker: 2
  frames_per_batch: 200
  updates_per_batch: 40
  total_frames: 500000
  buffer_size: 1000000
  eval_every_frames: 10000
  eval_episodes: 50
  checkpoint_every_frames: 50000
instructions:
  demonstrations: fetch_pick_and_place_places.jsonl
