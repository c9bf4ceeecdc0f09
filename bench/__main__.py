"""``python -m bench``: same as ``dolc-bench``."""

import sys

from .cli import main

sys.exit(main())
