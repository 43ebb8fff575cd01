"""The one glossary of tensordict keys. Every module takes its keys from here as overridable defaults.

| key                      | meaning                                                    | written by            |
|--------------------------|------------------------------------------------------------|-----------------------|
| ``observation``          | robot (and object) state, float32                          | env                   |
| ``achieved_goal``        | goal-space point the gripper/object is at                  | env                   |
| ``goal``                 | goal the actor is conditioned on                           | env (training) or planner (evaluation) |
| ``instruction``          | raw instruction code (vocabulary index or numeric vector)  | env in instruction mode |
| ``instruction_embedding``| encoded instruction fed to the distance head               | encoder               |
| ``distance``             | Dist(c, g), predicted ‖g′ − g*‖                            | distance head, planner |
| ``instruction_known``    | the encoder can read it (a familiar sentence)              | language encoder      |
| ``understood``           | planner's verdict: planned distance under the threshold (and the instruction known) | planner |
| ``target_goal``          | the demonstrated g*; metrics only, never a policy input    | env in instruction mode |
| ``is_success``           | the env's own success flag                                 | env                   |
| ``is_init``              | first step of an episode (the planner replans there)       | ``InitTracker``       |
| ``action``               | as in TorchRL                                              | actor                 |
| ``state_action_value``   | as in TorchRL                                              | critic                |
| ``steps_to_next_obs``    | as in TorchRL: steps from a transition to its bootstrap state (n-step returns) | HER buffer |
"""

OBSERVATION = "observation"
ACHIEVED_GOAL = "achieved_goal"
GOAL = "goal"
INSTRUCTION = "instruction"
INSTRUCTION_EMBEDDING = "instruction_embedding"
DISTANCE = "distance"
UNDERSTOOD = "understood"
INSTRUCTION_KNOWN = "instruction_known"
TARGET_GOAL = "target_goal"
SUCCESS = "is_success"
IS_INIT = "is_init"
ACTION = "action"
STATE_ACTION_VALUE = "state_action_value"
STEPS_TO_NEXT_OBS = "steps_to_next_obs"
REWARD = "reward"
DONE = "done"
NEXT = "next"
# HER relabels with the goal reached *after* the step: r_t depends on s_{t+1}.
NEXT_ACHIEVED_GOAL = (NEXT, ACHIEVED_GOAL)
