"""``python -m starsmear``: the command line."""

import sys

from starsmear.cli.main import main

sys.exit(main())
