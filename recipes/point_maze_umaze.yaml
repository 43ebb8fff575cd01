# PointMaze_UMaze-v3 (gymnasium-robotics): a point mass in a U-shaped maze, 2-d goals (x, y),
# 300-step episodes, success within 0.45 m (info["success"]). Episodes end at the goal
# (continuing_task: false), so a reached goal ends the return: HER marks a relabelled goal
# reached as terminal too. The env's own 0/1 reward trains the policy (buffer.reward: env).
base: base.yaml
env:
  task: PointMaze_UMaze-v3
  kwargs:
    continuing_task: false
  # the maze samples goals within 0.25 m of its free cells' centres; its desired_goal space
  # is unbounded, so the box the planner searches is set here
  goal_low: [-1.25, -1.25]
  goal_high: [1.25, 1.25]
policy:
  source: train
collector:
  # one env: episodes that end at their goal have no fixed length, and only one env's batches
  # keep every episode contiguous across update cycles
  frames_per_batch: 300
  total_frames: 200000
buffer:
  reward: env
evaluation:
  every_frames: 6000
  train_episodes: 20
  goal_pairs_episodes: 200
instructions:
  demonstrations: point_maze_umaze_places.jsonl
planner:
  # the maze's distances are metres over a 2.5 m box: a planned goal half a metre off is
  # still not understood
  refusal_floor: 0.5
