# FetchPush-v4: both cores collect (one env per worker, 2 episodes each per cycle, as the HER
# paper's per-worker cycle), 40 updates per cycle.
base: base.yaml
env:
  task: FetchPush-v4
policy:
  # The zoo's FetchPush policy (0.97 over 100 episodes) was trained with these settings for 700k
  # env steps (seed 0: 0.24 at 400k, first 0.9 at 600k, 50 episodes per evaluation;
  # benchmarks/results/policy_learning.json). policy.source=train trains one here.
  source: zoo
  workers: 2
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
