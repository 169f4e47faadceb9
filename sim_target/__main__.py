"""`python -m sim_target --config FILE`: run the virtual board as its own process."""

import sys

from sim_target.process import main

sys.exit(main())
