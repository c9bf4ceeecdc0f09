"""``python -m dolc_gym [--seed S]``: one trial per base configuration (:mod:`dolc_gym.selfcheck`); ``dolc-demo`` for videos."""

from __future__ import annotations

from typing import Sequence

from .cli import make_parser, run


def main(argv: Sequence[str] | None = None) -> None:
    ap = make_parser("python -m dolc_gym",
                     "One trial per base configuration with zero feed-forward (dolc-demo for videos).")
    ap.add_argument("--seed", type=int, default=0)
    seed = ap.parse_args(argv).seed
    from .selfcheck import print_table

    print_table(seed)


if __name__ == "__main__":
    raise SystemExit(run("python -m dolc_gym", main))
