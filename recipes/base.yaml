# The base recipe that every task recipe names as `base`. The library's defaults are the HER
# paper's DDPG hyperparameters (`goalmap keys` lists every key with its default and meaning), so
# this file states only what the task recipes share and the defaults do not say.
seed: 0
env:
  task: FetchReach-v4
logger:
  backend: csv
