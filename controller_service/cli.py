"""``controller-service``: run the tracking controller over CAN (``run``), or validate its config (``check``)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from controller_service.service import cli as service_cli


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="controller-service", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    service_cli.add_parser(sub)
    args = parser.parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    sys.exit(main())
