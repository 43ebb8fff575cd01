"""The names of the files in a run directory, in one place: every stage reads what another wrote.

run_dir/
  recipe.yaml        the resolved recipe
  policy.pt          stage 2: actor, critic, normaliser statistics   (train-policy)
  goal_pairs.pt      the policy's (asked goal, reached goal) pairs   (train-policy)
  checkpoint/        the training state for --resume, one TorchRL checkpoint
                     (train-NNN: train-policy, the RL baseline; bc-NNN: behaviour cloning)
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
# the files of the training checkpoints before torchrl.checkpoint's, refused by name on --resume
TRAIN_STATE_FILE = "train_state.pt"
BC_STATE_FILE = "bc_state.pt"
DISTANCE_FILE = "distance_head.pt"
STAGES_FILE = "stages.json"
SUMMARY_FILE = "summary.json"
METRICS_DIR = "metrics"
