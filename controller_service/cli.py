"""``controller-service``: run the controller over CAN (``run``) or reproduce the paper (``paper``)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence


def main(argv: Sequence[str] | None = None) -> int:
    from controller_service import paper
    from controller_service.service import cli as service_cli

    parser = argparse.ArgumentParser(prog="controller-service", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    service_cli.add_parser(sub)
    paper.add_parser(sub)
    args = parser.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
