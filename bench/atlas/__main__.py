"""``python -m bench.atlas``: same as ``dolc-atlas``."""

import sys

from .cli import main

sys.exit(main())
