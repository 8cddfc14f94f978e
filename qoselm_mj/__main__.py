"""`python -m qoselm_mj ...` is the `qoselm-mj` command."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
