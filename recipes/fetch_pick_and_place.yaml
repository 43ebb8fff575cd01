# FetchPickAndPlace-v4: the FetchPush settings (2 workers x 2 envs, 40 updates of batch 1024 per 200
# steps). Measured, seed 0 (100 episodes per evaluation): 0.33 at 400k, first 0.81 at 920k, 0.77 at
# 1M, 4,823 s of training on a 2-core Intel Xeon; that policy is the zoo's (recorded 0.74).
base: base.yaml
env:
  task: FetchPickAndPlace-v4
policy:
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
