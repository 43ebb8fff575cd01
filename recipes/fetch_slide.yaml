# FetchSlide-v4: the FetchPush settings (2 workers x 2 envs, 40 updates of batch 1024 per 200
# steps), bfloat16 updates where the CPU has amx_bf16 (auto). Measured on a 2-core Intel Xeon
# (bfloat16 there), 100 episodes per evaluation, seeds 0/1/2: first >= 0.5 at 340k/360k/300k,
# 0.72/0.56/0.54 at 700k; median first >= 0.5 at 340k (benchmarks/results/slide_auto/). Seed 0's
# 700k policy is the zoo's (recorded 0.60 over 500 episodes).
base: base.yaml
env:
  task: FetchSlide-v4
policy:
  # The zoo's policy by default (no policy training); policy.source=train trains one here.
  source: zoo
  batch_size: 1024
  workers: 2
  envs_per_worker: 2
  update_precision: auto
  frames_per_batch: 200
  updates_per_batch: 40
  total_frames: 2000000
  buffer_size: 1000000
  eval_every_frames: 10000
  eval_episodes: 50
  checkpoint_every_frames: 50000
instructions:
  demonstrations: fetch_slide_places.jsonl
