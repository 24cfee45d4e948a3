"""``robot-sim``: the offline lab's command line (``paper``: reproduce the paper's Section 4)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from robot_sim import paper


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="robot-sim", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    paper.add_parser(sub)
    args = parser.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
