# FetchSlide-v4: both cores collect (one env per worker, 2 episodes each per cycle, as the HER
# paper's per-worker cycle), 40 updates per cycle.
base: base.yaml
env:
  task: FetchSlide-v4
policy:
  workers: 2
  frames_per_batch: 200
  updates_per_batch: 40
  total_frames: 2000000
  buffer_size: 1000000
  eval_every_frames: 10000
  eval_episodes: 50
  checkpoint_every_frames: 50000
instructions:
  demonstrations: fetch_slide_places.jsonl
