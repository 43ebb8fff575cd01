# FetchReach-v4 with the bundled named places: the demo's default.
base: base.yaml
env:
  task: FetchReach-v4
policy:
  # The zoo's FetchReach policy: the demo needs no policy training. policy.source=train trains
  # one here with the settings below; the zoo's was trained that way.
  source: zoo
collector:
  total_frames: 8000
buffer:
  # A training radius below the env's 5 cm success radius makes the policy stop closer to its
  # goal, which the instruction stage needs (benchmarks/README.md, policy precision).
  reward: threshold
  reward_threshold: 0.03
loss:
  # 5 steps of reward in each TD target: a reached goal's value travels back five steps per
  # update, and the median of 3 seeds first reaches 0.95 at half the env steps of TD(0)
  # (benchmarks/README.md, stage 2).
  n_step: 5
evaluation:
  goal_pairs_episodes: 400
instructions:
  demonstrations: fetch_reach_places.jsonl
