# FetchSlide-v4: the FetchPush settings. The zoo's entry trains from this recipe with one command
# (its index records the command and how the stored weights were made).
base: fetch_push.yaml
env:
  task: FetchSlide-v4
policy:
  source: zoo
loss:
  # TD(0) until 3-step returns (Push's) are measured on Slide
  n_step: 1
buffer:
  # uniform replay until Push's motion share is measured on Slide
  motion_share: 0.0
collector:
  total_frames: 700000
evaluation:
  goal_pairs_episodes: 200
instructions:
  demonstrations: fetch_slide_places.jsonl
