# A new action space: the policy acts in a frame mirrored along y. Only the policy is retrained;
# the distance head of a run in the original frame is reused unchanged, with no new
# demonstrations:
#   goalmap train-policy recipes/fetch_reach_mirrored.yaml --out runs/mirrored
#   goalmap evaluate recipes/fetch_reach_mirrored.yaml --out runs/mirrored --distance-from runs/demo
base: fetch_reach.yaml
env:
  action_frame: mirror_y
policy:
  source: train   # the zoo's policy acts in the original frame

