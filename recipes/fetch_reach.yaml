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
evaluation:
  goal_pairs_episodes: 400
instructions:
  demonstrations: fetch_reach_places.jsonl
