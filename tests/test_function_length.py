"""No function over :data:`MAX_LINES` lines without a reason stated in its docstring (an AST walk
over the source, no dependency).

A function's length runs from its ``def`` line to its last line, docstring included, as a reader
scrolls through it; methods and nested functions count as functions of their own. A function may
be longer when its docstring holds a sentence starting with :data:`MARKER` that says why (for
example an exact formula best read in one piece).

:data:`ALLOWED` names the long functions left to other work, each with its reason; a test fails
once an entry is no longer long (or gone), so the list only shrinks.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

from helpers.source_tree import python_files

REPO = Path(__file__).resolve().parents[1]
#: The folders whose modules are checked (those that exist).
ROOTS = ("scslam_common", "frontend", "backend", "scslam")
#: The most lines a function may have without a stated reason.
MAX_LINES = 80
#: How a docstring states the reason: a sentence starting with these words.
MARKER = "Long because"
_MARKED = re.compile(r"(?:\A|[.!?:;]\s+|\n\s*)" + re.escape(MARKER) + r"\b")

#: (file, function name): long functions left to other work, with the reason.
ALLOWED: dict[tuple[str, str], str] = {}


def source_files() -> list[Path]:
    return python_files(REPO, ROOTS)


def function_lengths(source: str) -> list[tuple[int, str, int, str]]:
    """``(line, name, lines, docstring)`` of every function and method in ``source``."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            found.append((node.lineno, node.name, node.end_lineno - node.lineno + 1, ast.get_docstring(node) or ""))
    return sorted(found)


def states_reason(docstring: str) -> bool:
    """Whether a docstring holds a sentence starting with :data:`MARKER`."""
    return _MARKED.search(docstring) is not None


def long_functions(source: str) -> list[tuple[int, str, int]]:
    """``(line, name, lines)`` of the functions of ``source`` over :data:`MAX_LINES` lines whose
    docstring states no reason."""
    return [(line, name, n) for line, name, n, doc in function_lengths(source)
            if n > MAX_LINES and not states_reason(doc)]


def test_no_long_function_without_a_reason():
    found, allowed_seen = [], set()
    for path in source_files():
        rel = path.relative_to(REPO).as_posix()
        for line, name, n in long_functions(path.read_text(encoding="utf-8")):
            if (rel, name) in ALLOWED:
                allowed_seen.add((rel, name))
            else:
                found.append(f"{rel}:{line} {name} ({n} lines)")
    assert not found, (f"functions over {MAX_LINES} lines without a docstring sentence starting "
                       f"{MARKER!r} (split them into phases, or say why not):\n" + "\n".join(found))
    stale = sorted(f"{f} {name}: {why}" for (f, name), why in ALLOWED.items() if (f, name) not in allowed_seen)
    assert not stale, "ALLOWED entries no longer long (or gone): remove them:\n" + "\n".join(stale)


def _body(lines: int) -> str:
    return "".join(f"    x{i} = {i}\n" for i in range(lines))


def test_the_walk_counts_every_line_and_reads_the_marker():
    # 1 def line + 1 docstring line + 79 statements: 81 lines, one over
    long = 'def f():\n    """Does things."""\n' + _body(79)
    assert long_functions(long) == [(1, "f", 81)]
    assert long_functions('def f():\n    """Does things."""\n' + _body(78)) == []  # 80 lines: allowed
    reasoned = 'def f():\n    """Does things. Long because the formula reads best in one piece."""\n' + _body(79)
    assert long_functions(reasoned) == []
    assert long_functions('def f():\n    """Long because it is."""\n' + _body(79)) == []
    # the words inside a sentence are no reason, nor in a comment
    assert long_functions('def f():\n    """Not long because of anything."""\n' + _body(79)) == [(1, "f", 81)]
    assert long_functions("def f():\n    # Long because\n" + _body(79)) == [(1, "f", 81)]
    # methods and nested functions are functions of their own
    nested = "class C:\n    def m(self):\n        def g():\n" + "".join(f"            y{i} = {i}\n" for i in range(85))
    assert [(name, n) for _, name, n in long_functions(nested)] == [("m", 87), ("g", 86)]
