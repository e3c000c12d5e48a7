"""The layers stay layers (an AST walk over the source, no dependency):

(a) ``scslam_common`` imports nothing of ``frontend``, ``backend`` or ``scslam``;
(b) ``frontend`` and ``backend`` never import ``scslam`` nor each other;
(c) no module imports a private name (``from x import _y``) of another module, nor anything from a
    private module (``x._m``) of another package (``__future__`` excepted; tests are exempt).

Imports inside functions count as much as those at the top of a file. Each test lists every
violation it finds, as ``file:line: what``.

One short list names what is let through, each entry with its reason: :data:`THIRD_PARTY` (a
private API of another project used on purpose, with a fallback); a test fails once an entry is
no longer needed, so the list only shrinks.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
#: The folders whose modules are checked (those that exist).
ROOTS = ("scslam_common", "frontend", "backend", "scslam", "benchmarks", "experiments")
#: What each layer may not import.
FORBIDDEN = {
    "scslam_common": ("frontend", "backend", "scslam"),
    "frontend": ("scslam", "backend"),
    "backend": ("scslam", "frontend"),
}


#: (file, imported module): private APIs of other projects used on purpose.
THIRD_PARTY = {
    # torch's own weights-only allowlist, for Lightning files that pickle classes of absent
    # packages; read under contextlib.suppress with a minimal allowlist as the fallback.
    ("frontend/networks/weights_file.py", "torch._weights_only_unpickler"),
}
#: (file, imported module): known violations in modules owned by others, to be fixed there.


def source_files() -> list[Path]:
    files = []
    for root in ROOTS:
        if (REPO / root).is_dir():
            files += sorted(p for p in (REPO / root).rglob("*.py") if "__pycache__" not in p.parts)
    return files


def module_name(path: Path) -> str:
    """The dotted name of a file under the repository (``frontend/train/__init__.py`` -> ``frontend.train``)."""
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def package_of(path: Path) -> str:
    """The package a module belongs to (itself for an ``__init__.py``)."""
    name = module_name(path)
    return name if path.name == "__init__.py" else name.rpartition(".")[0]


def imports(path: Path) -> list[tuple[int, str, list[str]]]:
    """Every import of a file, at any depth: ``(line, absolute module, names imported from it)``
    (``names`` empty for ``import x``)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name, []) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            module = node.module or ""
            if node.level:  # relative: resolved against the importing module's package
                base = package_of(path).split(".")
                base = base[: len(base) - (node.level - 1)]
                module = ".".join([*base, module] if module else base)
            found.append((node.lineno, module, [alias.name for alias in node.names]))
    return found


def where(path: Path, line: int) -> str:
    return f"{path.relative_to(REPO)}:{line}"


def layer_violations() -> list[str]:
    out = []
    for path in source_files():
        layer = module_name(path).split(".")[0]
        banned = FORBIDDEN.get(layer, ())
        for line, module, _ in imports(path):
            top = module.split(".")[0]
            if top in banned:
                out.append(f"{where(path, line)}: {layer} imports {module}")
    return out


def private_imports() -> list[tuple[str, str, str]]:
    """``(file, imported module, message)`` for every import of a private name or module."""
    out = []
    for path in source_files():
        me, package, rel = module_name(path), package_of(path), str(path.relative_to(REPO))
        for line, module, names in imports(path):
            if module == "__future__":
                continue
            parts = module.split(".")
            for i, part in enumerate(parts):
                # a private module is usable by the modules of the package that holds it
                if part.startswith("_") and not part.startswith("__"):
                    owner = ".".join(parts[:i])
                    if not owner or not (package == owner or package.startswith(owner + ".")):
                        out.append((rel, module, f"{rel}:{line}: {me} imports the private module {module}"))
                    break
            private = [n for n in names if n.startswith("_") and not n.startswith("__")]
            if private:
                out.append((rel, module, f"{rel}:{line}: {me} imports private name(s) {', '.join(private)} from {module}"))
    return out


def private_violations() -> list[str]:
    return [msg for rel, module, msg in private_imports() if (rel, module) not in THIRD_PARTY]


def test_the_walk_sees_the_layers():
    names = {module_name(p) for p in source_files()}
    assert {"scslam_common", "frontend", "backend", "scslam", "frontend.train", "frontend.networks.factory"} <= names


def test_common_frontend_and_backend_do_not_import_the_layers_above_or_beside_them():
    violations = layer_violations()
    assert not violations, "layering violations:\n" + "\n".join(violations)


def test_no_module_imports_private_names_of_another():
    violations = private_violations()
    assert not violations, "private imports:\n" + "\n".join(violations)


def test_the_lists_of_exceptions_hold_only_imports_that_still_exist():
    found = {(rel, module) for rel, module, _ in private_imports()}
    gone = sorted((THIRD_PARTY) - found)
    assert not gone, f"fixed, remove from THIRD_PARTY: {gone}"


@pytest.mark.parametrize(("text", "package", "expected"), [
    ("from frontend.networks.disp_resnet import _head_dtype\n", "frontend.networks", True),
    ("from backend._util import as_pose\n", "backend", False),
    ("from backend._util import as_pose\n", "scslam", True),
    ("from ._util import as_pose\n", "backend", False),
    ("def f():\n    from scslam.pipeline import _helper\n", "benchmarks", True),
    ("from __future__ import annotations\n", "scslam_common", False),
])
def test_private_rule_on_examples(tmp_path, monkeypatch, text, package, expected):
    folder = tmp_path.joinpath(*package.split("."))
    folder.mkdir(parents=True)
    (folder / "mod.py").write_text(text)
    monkeypatch.setitem(globals(), "REPO", tmp_path)
    monkeypatch.setitem(globals(), "ROOTS", (package.split(".")[0],))
    assert bool(private_violations()) is expected, private_violations()
