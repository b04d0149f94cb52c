"""python -m rtbench: the rtbench command."""

import sys

from rtbench.cli import main

sys.exit(main())
