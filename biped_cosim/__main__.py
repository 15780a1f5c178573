"""`python -m biped_cosim ...`: the `biped-cosim` command line (biped_cosim.app.cli)."""

import sys

from biped_cosim.app.cli import main

if __name__ == "__main__":
    sys.exit(main())
