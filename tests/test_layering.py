"""The layers stay layers (an AST walk over the source, no dependency):

(a) ``scslam_common`` imports nothing of ``frontend``, ``backend`` or ``scslam``;
(b) ``frontend`` and ``backend`` never import ``scslam`` nor each other;
(c) no module imports a private name (``from x import _y``) of another module, nor anything from a
    private module (``x._m``) of another package (``__future__`` excepted; tests are exempt);
(d) inside ``scslam``, the streaming library ``scslam.slam`` imports none of the packages above it
    (:data:`INNER_FORBIDDEN`), and ``scslam.cli`` and ``scslam.app`` are imported only by the
    packages :data:`ONLY_IMPORTED_BY` names (tests, benchmarks and experiments are their clients);
(e) no import cycle between the modules of the product (:data:`PRODUCT`), nor between the
    sub-packages of ``scslam`` (``slam``, ``app``, ``cli``, ``report``, ...), where importing
    ``a.b.c`` also imports the packages ``a.b`` and ``a`` (unless they hold the importer).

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
from helpers.source_tree import python_files

REPO = Path(__file__).resolve().parents[1]
#: The folders whose modules are checked (those that exist).
ROOTS = ("scslam_common", "frontend", "backend", "scslam", "benchmarks", "experiments")
#: What each layer may not import.
FORBIDDEN = {
    "scslam_common": ("frontend", "backend", "scslam"),
    "frontend": ("scslam", "backend"),
    "backend": ("scslam", "frontend"),
}


#: The packages of the product, whose modules the rules (d) and (e) check.
PRODUCT = ("scslam_common", "frontend", "backend", "scslam")
#: What each package inside ``scslam`` may not import: the streaming library knows no command
#: line, application, report, evaluation, training or viewer.
INNER_FORBIDDEN = {
    "scslam.slam": ("scslam.cli", "scslam.app", "scslam.report", "scslam.evaluation", "scslam.training",
                    "scslam.viz"),
}
#: Package -> the only packages of the product that may import it: nothing imports the command
#: line (but its own ``__main__``); only the command line runs the application. (``scslam``'s lazy
#: re-exports of ``scslam.run_slam`` name their modules in a string, not in an import.)
ONLY_IMPORTED_BY = {
    "scslam.cli": ("scslam.cli",),
    "scslam.app": ("scslam.app", "scslam.cli"),
}

#: (file, imported module): private APIs of other projects used on purpose.
THIRD_PARTY = {
    # torch's own weights-only allowlist, for Lightning files that pickle classes of absent
    # packages; read under contextlib.suppress with a minimal allowlist as the fallback.
    ("frontend/networks/weights_file.py", "torch._weights_only_unpickler"),
}
#: (file, imported module): known violations in modules owned by others, to be fixed there.


def source_files() -> list[Path]:
    return python_files(REPO, ROOTS)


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


def within(module: str, package: str) -> bool:
    """``module`` is ``package`` or one of its modules."""
    return module == package or module.startswith(package + ".")


def product_files() -> list[Path]:
    return [p for p in source_files() if module_name(p).split(".")[0] in PRODUCT]


def inner_violations() -> list[str]:
    """Rule (d), as ``file:line: what``."""
    out = []
    for path in product_files():
        me = module_name(path)
        for line, module, _ in imports(path):
            for package, banned in INNER_FORBIDDEN.items():
                hit = [b for b in banned if within(me, package) and within(module, b)]
                out += [f"{where(path, line)}: {me} imports {module} ({package} may not import {b})" for b in hit]
            for package, allowed in ONLY_IMPORTED_BY.items():
                if within(module, package) and not any(within(me, a) for a in allowed):
                    out.append(f"{where(path, line)}: {me} imports {module} (only {', '.join(allowed)} may)")
    return out


def module_graph() -> dict[str, set[str]]:
    """Module -> the modules of the product its imports load, at any depth of the file: the module
    named, a submodule named in ``from package import module``, and the packages above each of
    those that do not also hold the importer."""
    files = product_files()
    known = {module_name(p) for p in files}
    graph: dict[str, set[str]] = {}
    for path in files:
        me = module_name(path)
        loaded = set()
        for _, module, names in imports(path):
            for target in (module, *(f"{module}.{n}" for n in names)):
                if target in known:
                    parts = target.split(".")
                    loaded |= {".".join(parts[:k]) for k in range(1, len(parts) + 1)}
        graph[me] = {m for m in loaded & known if m != me and not within(me, m)}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The groups of nodes that reach each other (the strongly connected components over one
    node), each sorted; nodes missing from ``graph`` have no edges."""
    reach = {}
    for node in graph:
        seen, todo = set(), list(graph[node])
        while todo:
            n = todo.pop()
            if n not in seen:
                seen.add(n)
                todo += graph.get(n, ())
        reach[node] = seen
    groups = {frozenset(n for n in reach[m] if m in reach.get(n, ())) for m in graph if m in reach[m]}
    return sorted(sorted(g) for g in groups)


def package_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """The module graph folded onto the sub-packages (and top-level modules) of ``scslam``:
    ``scslam.app.run -> scslam.slam.api`` is ``app -> slam``."""
    out: dict[str, set[str]] = {}
    for me, targets in graph.items():
        a = me.split(".")
        if a[0] != "scslam" or len(a) < 2:
            continue
        out.setdefault(a[1], set())
        for target in targets:
            b = target.split(".")
            if b[0] == "scslam" and len(b) > 1 and b[1] != a[1]:
                out[a[1]].add(b[1])
    return out


def test_the_walk_sees_the_layers():
    names = {module_name(p) for p in source_files()}
    assert {"scslam_common", "frontend", "backend", "scslam", "frontend.train", "frontend.networks.factory"} <= names


def test_common_frontend_and_backend_do_not_import_the_layers_above_or_beside_them():
    violations = layer_violations()
    assert not violations, "layering violations:\n" + "\n".join(violations)


def test_the_streaming_library_imports_no_layer_above_it_and_nothing_imports_the_command_line():
    violations = inner_violations()
    assert not violations, "layering violations inside scslam:\n" + "\n".join(violations)


def test_no_import_cycle_between_modules():
    found = cycles(module_graph())
    assert not found, "import cycles (imports inside functions count):\n" + "\n".join(" <-> ".join(c) for c in found)


def test_no_import_cycle_between_the_packages_of_scslam():
    graph = package_graph(module_graph())
    assert {"slam", "app", "cli", "training", "evaluation", "report", "viz", "config", "datasets"} <= set(graph)
    found = cycles(graph)
    assert not found, "package-level import cycles in scslam:\n" + "\n".join(" <-> ".join(c) for c in found)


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


def _tree(tmp_path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        path = tmp_path / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)


@pytest.mark.parametrize(("files", "expected"), [
    ({"scslam/slam/mod.py": "def f():\n    from scslam.report import write_run_report\n"}, 1),
    ({"scslam/slam/mod.py": "import scslam.training.adapt\n"}, 1),
    ({"scslam/slam/mod.py": "from scslam.slam import system\n"}, 0),
    ({"scslam/report.py": "from scslam.cli.console import Console\n"}, 1),
    ({"scslam/training/x.py": "from scslam.app.run import run_slam\n"}, 1),
    ({"scslam/cli/x.py": "from scslam.app.run import run_slam\n"}, 0),
    ({"scslam/cli/__main__.py": "from scslam.cli import main\n"}, 0),
])
def test_inner_rules_on_examples(tmp_path, monkeypatch, files, expected):
    _tree(tmp_path, files)
    monkeypatch.setitem(globals(), "REPO", tmp_path)
    assert len(inner_violations()) == expected, inner_violations()


def test_cycle_rules_on_examples(tmp_path, monkeypatch):
    _tree(tmp_path, {
        "scslam/__init__.py": "", "scslam/a/__init__.py": "", "scslam/b/__init__.py": "",
        "scslam/a/one.py": "def f():\n    from scslam.b.two import g\n",  # inside a function: counts
        "scslam/b/two.py": "from scslam.a import one\n",  # the submodule one, and the package scslam.a
        "scslam/b/three.py": "from scslam.b import two\n",  # its own package: no edge to scslam.b
        "scslam/c.py": "import scslam.a.one\n",
    })
    monkeypatch.setitem(globals(), "REPO", tmp_path)
    graph = module_graph()
    assert graph["scslam.b.two"] == {"scslam.a", "scslam.a.one"}
    assert graph["scslam.b.three"] == {"scslam.b.two"}
    assert graph["scslam.c"] == {"scslam.a", "scslam.a.one"}
    assert cycles(graph) == [["scslam.a.one", "scslam.b.two"]]
    assert package_graph(graph) == {"a": {"b"}, "b": {"a"}, "c": {"a"}}
    assert cycles(package_graph(graph)) == [["a", "b"]]
    assert cycles({"x": {"y"}, "y": {"z"}, "z": set()}) == []
