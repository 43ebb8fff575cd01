# FetchPickAndPlace-v4: the FetchPush settings (2 workers x 2 envs, 40 updates of batch 1024 per 200
# steps). Measured, seeds 0, 1, 2 (100 episodes per evaluation): 0.77, 0.77, 0.76 at 1M (best
# 0.83, 0.81, 0.78; the median of the three peaks at 0.78), ~4,800-5,100 s of training each on a
# 2-core Intel Xeon. Seed 0's policy is the zoo's (recorded 0.74).
base: base.yaml
env:
  task: FetchPickAndPlace-v4
policy:
  # The zoo's policy by default (no policy training); policy.source=train trains one here.
  source: zoo
  batch_size: 1024
  workers: 2
  envs_per_worker: 2
  frames_per_batch: 200
  updates_per_batch: 40
  total_frames: 1000000
  buffer_size: 1000000
  eval_every_frames: 10000
  eval_episodes: 50
  checkpoint_every_frames: 50000
instructions:
  demonstrations: fetch_pick_and_place_places.jsonl
