# FetchSlide-v4: the FetchPush settings (2 workers x 2 envs, 40 updates of batch 1024 per 200
# steps); not yet trained to its target here.
base: base.yaml
env:
  task: FetchSlide-v4
policy:
  batch_size: 1024
  workers: 2
  envs_per_worker: 2
  frames_per_batch: 200
  updates_per_batch: 40
  total_frames: 2000000
  buffer_size: 1000000
  eval_every_frames: 10000
  eval_episodes: 50
  checkpoint_every_frames: 50000
instructions:
  demonstrations: fetch_slide_places.jsonl
