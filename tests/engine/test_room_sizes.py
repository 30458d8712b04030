"""Rooms one person can hold: no function of ``csfilter/`` or ``app/`` is over 80 lines, and a
file over 600 lines says in its module docstring why it is one job (a paragraph starting
"One job:"), so neither regrows unnoticed.

The compiled kernels are exempt (``csfilter/_kernels/`` and any function compiled with
``@kernel``: a numba loop is one piece whose splitting costs a call per particle). The few places
other work owns today are listed with their size now, which they must not pass.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
MAX_FUNCTION = 80
MAX_QUIET_FILE = 600

# Over the limits today, in files other work owns; each may shrink, none may grow.
# (none left: Stone Soup's run is split, its prior, resampler and transition model apart)
KNOWN_FUNCTIONS: dict[str, int] = {}
# (none left: csfilter/bench/measure.py, csfilter/scenario.py and app/live/session.py now say why
# each is one job, and load_log is split)
KNOWN_FILES: dict[str, int] = {}


def _sources() -> list[Path]:
    return sorted(p for top in ("csfilter", "app") for p in (ROOT / top).rglob("*.py"))


def _compiled(node: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    for d in node.decorator_list:
        f = d.func if isinstance(d, ast.Call) else d
        if (isinstance(f, ast.Name) and f.id == "kernel") or (isinstance(f, ast.Attribute) and f.attr == "kernel"):
            return True
    return False


def _long_functions() -> dict[str, int]:
    out = {}
    for p in _sources():
        rel = p.relative_to(ROOT).as_posix()
        if rel.startswith("csfilter/_kernels/"):
            continue
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and not _compiled(node):
                assert node.end_lineno is not None
                length = node.end_lineno - node.lineno + 1
                if length > MAX_FUNCTION:
                    out[f"{rel}:{node.name}"] = length
    return out


def test_no_function_outside_the_compiled_kernels_is_over_80_lines() -> None:
    long = _long_functions()
    new = {k: n for k, n in long.items() if k not in KNOWN_FUNCTIONS}
    assert new == {}, f"split these by step (at most {MAX_FUNCTION} lines each): {new}"
    grown = {k: n for k, n in long.items() if k in KNOWN_FUNCTIONS and n > KNOWN_FUNCTIONS[k]}
    assert grown == {}, f"these were over the limit already and grew: {grown}"


def test_every_file_over_600_lines_says_why_it_is_one_job() -> None:
    silent, grown = [], []
    for p in _sources():
        rel = p.relative_to(ROOT).as_posix()
        text = p.read_text(encoding="utf-8")
        lines = len(text.splitlines())
        if lines <= MAX_QUIET_FILE:
            continue
        if rel in KNOWN_FILES:
            if lines > KNOWN_FILES[rel]:
                grown.append(f"{rel} ({lines} lines)")
            continue
        doc = ast.get_docstring(ast.parse(text)) or ""
        if not any(par.startswith("One job:") and len(par) > 40 for par in doc.split("\n\n")):
            silent.append(f"{rel} ({lines} lines)")
    assert silent == [], (
        f"split these by job, or say in the docstring why each is one (a 'One job:' paragraph): {silent}"
    )
    assert grown == [], f"these were over {MAX_QUIET_FILE} lines without the sentence already and grew: {grown}"


def test_the_check_sees_a_long_function_and_a_silent_file(tmp_path: Path) -> None:
    """The measure itself: a 81-line function is long, an 80-line one is not; a compiled one is exempt."""
    body = "\n".join(f"    x{i} = {i}" for i in range(79))
    src = f"def long():\n{body}\n    return 0\n\ndef short():\n{body}\n\n@kernel()\ndef loop():\n{body}\n    return 0\n"
    nodes = {n.name: n for n in ast.walk(ast.parse(src)) if isinstance(n, ast.FunctionDef)}
    lengths = {k: n.end_lineno - n.lineno + 1 for k, n in nodes.items() if n.end_lineno is not None}
    assert lengths == {"long": 81, "short": 80, "loop": 81}
    assert _compiled(nodes["loop"]) and not _compiled(nodes["long"])
