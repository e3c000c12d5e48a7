"""The project's Python files, for the tests that read the source (layering, function length).

Importable as ``helpers.source_tree`` (``pythonpath = ["tests"]`` in pyproject.toml).
"""

from __future__ import annotations

from pathlib import Path


def python_files(repo: Path, roots: tuple[str, ...]) -> list[Path]:
    """Every ``.py`` file under the folders ``roots`` of ``repo`` (those that exist), sorted per folder."""
    files = []
    for root in roots:
        if (repo / root).is_dir():
            files += sorted(p for p in (repo / root).rglob("*.py") if "__pycache__" not in p.parts)
    return files
