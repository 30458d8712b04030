"""The project's own files say what its metadata says: the licence, the Python it needs, and the
design notes its docstrings cite (each citation names a section that exists)."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]


def test_the_licence_file_is_the_mit_licence_the_metadata_names() -> None:
    assert PROJECT["license"] == {"text": "MIT"}
    text = (ROOT / "LICENSE").read_text(encoding="utf-8")
    assert text.startswith("MIT License\n") and "Copyright (c)" in text and "the csfilter authors" in text
    assert 'THE SOFTWARE IS PROVIDED "AS IS"' in text


def test_the_readme_states_the_python_the_package_requires() -> None:
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert PROJECT["requires-python"] == ">=3.11"
    assert f'`requires-python = "{PROJECT["requires-python"]}"`' in readme.split("```")[0]  # the first screen


def test_every_design_note_a_source_cites_is_in_docs_design_md() -> None:
    design = (ROOT / "docs" / "design.md").read_text(encoding="utf-8")
    sections = {int(n) for n in re.findall(r"^## (\d+)\. ", design, re.M)}
    cited: list[tuple[str, int]] = []
    stale: list[str] = []
    for path in sorted(
        [*(ROOT / "csfilter").rglob("*.py"), *(ROOT / "app").rglob("*.py"), *(ROOT / "static").glob("*.js")]
    ):
        text = path.read_text(encoding="utf-8")
        rel = str(path.relative_to(ROOT))
        stale += [rel] if "DESIGN.md" in text else []
        cited += [(rel, int(n)) for n in re.findall(r"docs/design\.md (?:section |§)(\d+)", text)]
    assert stale == []  # the notes live in the project: docs/design.md
    assert cited, "the docstrings cite the design notes"
    assert [c for c in cited if c[1] not in sections] == []
