"""The names of the files in a run directory, in one place: every stage reads what another wrote.

run_dir/
  recipe.yaml        the resolved recipe
  policy.pt          stage 2: actor, critic, normaliser statistics   (train-policy)
  goal_pairs.pt      the policy's (asked goal, reached goal) pairs   (train-policy)
  train_state.pt     optimiser, targets, progress, for --resume      (train-policy)
  replay_buffer/     the replay buffer, for --resume                 (train-policy)
  distance_head.pt   stage 1: the distance head                      (train-distance)
  stages.json        wall time and figures of each stage
  metrics/           TorchRL logger output (CSV, or wandb offline)
  summary.json       the evaluation                                  (evaluate)
"""

RECIPE_FILE = "recipe.yaml"
LOCK_FILE = ".lock"  # the process that owns the run directory
POLICY_FILE = "policy.pt"
GOAL_PAIRS_FILE = "goal_pairs.pt"
CHECKPOINT_DIR = "checkpoint"
TRAIN_STATE_FILE = "train_state.pt"  # inside CHECKPOINT_DIR
BUFFER_FILE = "replay_buffer.pt"  # inside CHECKPOINT_DIR
BC_STATE_FILE = "bc_state.pt"  # inside CHECKPOINT_DIR: behaviour cloning's training state
DISTANCE_FILE = "distance_head.pt"
STAGES_FILE = "stages.json"
SUMMARY_FILE = "summary.json"
METRICS_DIR = "metrics"
