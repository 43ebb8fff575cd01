# FetchPickAndPlace-v4: the FetchPush settings, and half of the training episodes start with the
# object held in the gripper (the HER paper's curriculum for this task), so that lifting to goals
# in the air is seen long before grasping is learned.
base: fetch_push.yaml
env:
  task: FetchPickAndPlace-v4
policy:
  source: zoo
  grasped_start: 0.5
# TD(0) and uniform replay, not Push's levers: with grasped starts these settings are measured to
# 0.9 (docs/performance.md); without them, the levers lifted the block off the floor sooner but
# no higher, and grasped starts with the levers are unmeasured.
loss:
  n_step: 1
buffer:
  motion_share: 0.0
collector:
  total_frames: 500000
evaluation:
  goal_pairs_episodes: 200
instructions:
  demonstrations: fetch_pick_and_place_places.jsonl
