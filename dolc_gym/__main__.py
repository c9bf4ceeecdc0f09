"""``python -m dolc_gym [--seed S]``: one trial per base configuration (:mod:`dolc_gym.selfcheck`); ``dolc-demo`` for videos."""

import argparse

from . import __version__
from .selfcheck import print_table

if __name__ == "__main__":
    ap = argparse.ArgumentParser(prog="python -m dolc_gym", description="one trial per base configuration with zero feed-forward (dolc-demo for videos)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--version", action="version", version=f"dolc_gym {__version__}")
    print_table(ap.parse_args().seed)
