"""docs/architecture.md names every module of ``inspector/`` and ``model/``: by its path
(``model/detector/lru.py``), its path inside its package (``detector/lru.py``, as the doc's tables
of rooms write it) or its dotted name (``model.detector.lru``)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOC = (REPO / "docs" / "architecture.md").read_text(encoding="utf-8")
MODULES = sorted(
    path.relative_to(REPO)
    for package in ("inspector", "model")
    for path in (REPO / package).rglob("*.py")
    if path.name != "__init__.py"
)


def names_of(module: Path) -> tuple[str, ...]:
    """How the doc may name ``module``: its path, its path inside its package, its dotted name."""
    inside = Path(*module.parts[1:])
    return module.as_posix(), inside.as_posix(), ".".join(module.with_suffix("").parts)


def named(name: str) -> bool:
    """Whether the doc holds ``name`` whole: not as the tail of a longer path or name
    (``scene.py`` in ``decoder_scene.py`` or ``inspector/scene.py``), nor the head of one."""
    return re.search(rf"(?<![\w/.]){re.escape(name)}(?![\w/])", DOC) is not None


def test_modules_are_found():
    assert len(MODULES) > 50


@pytest.mark.parametrize("module", MODULES, ids=lambda m: m.as_posix())
def test_architecture_doc_names_every_module(module: Path):
    assert any(named(name) for name in names_of(module)), f"docs/architecture.md does not name {module}"
