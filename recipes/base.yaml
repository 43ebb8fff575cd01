# The base recipe that every task recipe names as `base`: the place for what all of a lab's
# recipes share and the library's defaults do not say (a logger, a device, a seed). The
# defaults are the HER paper's DDPG hyperparameters (`goalmap keys` lists every key with its
# default and meaning), so this file sets nothing today; a key set here must differ from its
# default (tests/test_config.py).
{}
