"""`python -m app`: the `atmos-warp` command."""

import sys

from app.cli import main

sys.exit(main())
