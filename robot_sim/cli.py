"""``robot-sim``: the offline lab's command line (``paper``: reproduce the paper's Section 4).

Exit codes: 0 done; 2 bad arguments (the message names the option and what is allowed); 1 the
run failed (e.g. its outputs could not be written).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from controller_service.law.validation import ValidationError
from robot_sim import paper

EXIT_OK, EXIT_FAILURE, EXIT_USAGE = 0, 1, 2


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="robot-sim", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    paper.add_parser(sub)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except ValidationError as error:
        print(f"robot-sim: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as error:
        print(f"robot-sim: failed: {error}", file=sys.stderr)
        return EXIT_FAILURE


if __name__ == "__main__":
    sys.exit(main())
