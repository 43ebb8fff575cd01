# FetchReach-v4 with the bundled named places: the demo's default.
base: base.yaml
env:
  task: FetchReach-v4
policy:
  # The zoo's FetchReach policy: the demo needs no policy training. policy.source=train trains
  # one here with the settings below (~75 s); the zoo's was trained that way.
  source: zoo
  total_frames: 8000
  # A 3 cm training radius (the env's success radius is 5 cm): the policy then stops ~1 cm from
  # its goal instead of ~3.5 cm, which the instruction stage needs (measured: 36 mm at 5 cm,
  # 11 mm at 3 cm, 6 mm at 2 cm; 2 cm learns more slowly).
  reward_threshold: 0.03
  goal_pairs_episodes: 400
instructions:
  demonstrations: fetch_reach_places.jsonl
