# FetchSlide-v4: the FetchPush settings, trained longer (Slide learns slowest of the four).
base: fetch_push.yaml
env:
  task: FetchSlide-v4
policy:
  source: zoo
collector:
  total_frames: 2000000
evaluation:
  goal_pairs_episodes: 200
instructions:
  demonstrations: fetch_slide_places.jsonl
