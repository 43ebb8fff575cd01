# FetchSlide-v4: the FetchPush settings. The zoo's entry trains from this recipe with one command
# (its index records the command and how the stored weights were made).
base: fetch_push.yaml
env:
  task: FetchSlide-v4
policy:
  source: zoo
# TD(0) and uniform replay, not Push's levers: on Slide (one seed) the levers took off sooner,
# then ran level with these settings' median or below it (docs/performance.md).
loss:
  n_step: 1
buffer:
  motion_share: 0.0
collector:
  total_frames: 700000
evaluation:
  goal_pairs_episodes: 200
instructions:
  demonstrations: fetch_slide_places.jsonl
