import sys

from torchrl_goalmap.cli import main

sys.exit(main())
