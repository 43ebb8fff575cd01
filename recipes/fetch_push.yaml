# FetchPush-v4: both cores collect (2 workers x 2 envs, one episode each per cycle), 40 updates
# of batch 1024 per cycle of 200 steps, the learner on both cores while the workers wait.
base: base.yaml
env:
  task: FetchPush-v4
policy:
  # The zoo's FetchPush policy (0.97 over 100 episodes) was trained for 700k env steps with the
  # earlier settings: batch 256, one env per worker (seed 0: 0.24 at 400k, first 0.9 at 600k).
  # policy.source=train trains one here, with these settings.
  source: zoo
  # Measured (benchmarks/results/policy_learning.json), success at 400k: batch 1024 in float32
  # seeds 0/1/2 0.87/0.85/0.94, median 0.87 (100 episodes per evaluation; ~2,960 s of training
  # each on a 2-core AMD EPYC);
  # seed 0 only: batch 512 0.52, batch 256 0.24 (50 episodes).
  # auto: bfloat16 hidden layers in the update where the CPU has amx_bf16 (precision.py), float32
  # elsewhere. Measured on a 2-core Intel Xeon with amx_bf16 (push_bf16/): seeds 0/1 0.95/0.92 at
  # 400k in 1,368/1,383 s of training, where float32 took 1,895 s (seed 3: 0.96).
  update_precision: auto
  batch_size: 1024
  workers: 2
  envs_per_worker: 2
  frames_per_batch: 200
  updates_per_batch: 40
  total_frames: 700000
  buffer_size: 1000000
  eval_every_frames: 10000
  eval_episodes: 50
  checkpoint_every_frames: 50000
  # Push ends ~3 cm from its goal (median), so the distance head needs many (g, g') pairs to
  # average that scatter out (measured, places: 200 pairs 0.89 vs oracle 0.97, goal error 16 mm;
  # 1000 pairs 0.98 vs 0.97, 9 mm).
  goal_pairs_episodes: 1000
instructions:
  demonstrations: fetch_push_places.jsonl
