"""Run every benchmark module and print the table (markdown, so it pastes into the README)."""

from __future__ import annotations

import importlib
import pkgutil
import sys
from pathlib import Path

from bench.common import Row

HEADER = ["benchmark", "median", "target", "met", "note"]


def main() -> int:
    names = sorted(m.name for m in pkgutil.iter_modules([str(Path(__file__).parent)]) if m.name.startswith("bench_"))
    only = set(sys.argv[1:])
    rows: list[Row] = []
    for name in names:
        if only and name not in only:
            continue
        print(f"running {name} ...", file=sys.stderr, flush=True)
        rows.extend(importlib.import_module(f"bench.{name}").run())
    lines = [HEADER, ["---"] * len(HEADER), *(r.cells() for r in rows)]
    for cells in lines:
        print("| " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
