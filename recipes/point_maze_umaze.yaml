# PointMaze_UMaze-v3 (gymnasium-robotics): a point mass in a U-shaped maze, 2-d goals (x, y),
# 300-step episodes, success within 0.45 m (info["success"]). Episodes end at the goal
# (continuing_task: false), so a reached goal ends the return: HER marks a relabelled goal
# reached as terminal too.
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
  frames_per_batch: 100
  total_frames: 200000
buffer:
  # -[d > 0.45 m], the env's own success radius, on every sampled transition: a step that
  # does not arrive costs, so the actor is driven toward the goal from the start. With the
  # env's own 0/1 reward (buffer.reward: env) and the action penalty below at its Fetch value,
  # the deterministic actor stayed near zero force (benchmarks/README.md, PointMaze).
  reward: threshold
  reward_threshold: 0.45
loss:
  # the action is a force: a penalty on it holds the point mass still
  action_l2: 0.0
  # 5 steps of reward in each TD target: over 300-step episodes a reached goal's value
  # travels back five steps per update (0.9 success in half the env steps of TD(0),
  # benchmarks/README.md, stage 2); a goal reached within them ends the sum there
  n_step: 5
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
