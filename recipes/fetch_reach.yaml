# FetchReach-v4 with the bundled named places: the demo's default.
base: base.yaml
env:
  task: FetchReach-v4
policy:
  total_frames: 6000
instructions:
  demonstrations: fetch_reach_places.jsonl
