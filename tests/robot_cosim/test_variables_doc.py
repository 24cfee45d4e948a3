"""docs/cosim.md lists the variables of both FMUs as their interface tables declare them."""

from __future__ import annotations

from pathlib import Path

from robot_cosim.variables_doc import section

DOC = Path(__file__).resolve().parents[2] / "docs" / "cosim.md"


def test_docs_list_the_variables_of_both_fmus() -> None:
    assert section() in DOC.read_text(), "regenerate: python -m robot_cosim.variables_doc --write docs/cosim.md"
