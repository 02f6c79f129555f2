"""
The architecture the folder tree shows, checked from the imports of every module of ``sb3_course``: the algorithm
folders stand side by side and never import each other; the floors below them import no algorithm; nothing inside
imports the package root; the launcher, one package, sits on top and nothing but ``__main__`` and the package face
imports it; no module is over 650 lines.
"""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "sb3_course"
ALGORITHM_FOLDERS = ("reinforce", "fqi", "tabular")
# the floors the algorithms stand on, and the callbacks beside them: none imports an algorithm folder
# (compare: its Python API, runs, executors and statistics; its command is the launcher's)
LOWER_FLOORS = ("common", "offline", "planning", "envs", "callbacks", "wrappers", "policies", "compare")
LAUNCHER = ("launcher",)
# a module's most lines: room for an algorithm class on SB3's scale (its off_policy_algorithm.py is 620 lines)
MAX_LINES = 650
MODULES = sorted(path for path in PACKAGE.rglob("*.py") if "hyperparams" not in path.parts)


def _part(path: Path) -> str:
    """:return: the top-level part of the package a module belongs to (``fqi``, ``common``, ``launcher``, ...)"""
    relative = path.relative_to(PACKAGE)
    return relative.parts[0].removesuffix(".py")


def _imports(path: Path) -> list[str]:
    """:return: every module name imported by ``path``, at any depth (lazy imports inside functions too)"""
    names: list[str] = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module is not None and node.level == 0:
            names += [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
    return names


def _parts_imported(path: Path) -> set[str]:
    return {name.split(".")[1] for name in _imports(path) if name.startswith("sb3_course.")}


def test_modules_found() -> None:
    assert len(MODULES) > 20
    assert {_part(path) for path in MODULES} >= {*ALGORITHM_FOLDERS, *LOWER_FLOORS, *LAUNCHER, "__main__", "__init__"}


@pytest.mark.parametrize("path", MODULES, ids=lambda path: str(path.relative_to(PACKAGE)))
def test_module_size(path: Path) -> None:
    n_lines = len(path.read_text().splitlines())
    assert n_lines <= MAX_LINES, f"{path.relative_to(PACKAGE)} has {n_lines} lines (at most {MAX_LINES})"


@pytest.mark.parametrize("path", MODULES, ids=lambda path: str(path.relative_to(PACKAGE)))
def test_import_rules(path: Path) -> None:
    part = _part(path)
    names = _imports(path)
    if path != PACKAGE / "__init__.py":
        # the package face imports the folders; nothing inside imports the face
        assert "sb3_course" not in names, f"{path.relative_to(PACKAGE)} imports the package root"
    imported = _parts_imported(path) - {part}
    if part in ALGORITHM_FOLDERS:
        assert not imported & set(ALGORITHM_FOLDERS), f"{path.relative_to(PACKAGE)} imports another algorithm folder"
    if part in LOWER_FLOORS:
        assert not imported & set(ALGORITHM_FOLDERS), f"{path.relative_to(PACKAGE)} imports an algorithm folder"
    # (the package face's register_with_zoo() imports the launcher lazily, for people who drive the zoo from Python)
    if part not in (*LAUNCHER, "__main__", "__init__"):
        assert not imported & set(LAUNCHER), f"{path.relative_to(PACKAGE)} imports the launcher"


def test_no_import_cycle_between_parts() -> None:
    graph: dict[str, set[str]] = {}
    for path in MODULES:
        if path != PACKAGE / "__init__.py":
            graph.setdefault(_part(path), set()).update(_parts_imported(path) - {_part(path)})

    def reaches(start: str, goal: str, seen: set[str]) -> bool:
        return any(part == goal or reaches(part, goal, seen | {part}) for part in graph.get(start, set()) - seen)

    cycles = sorted(part for part in graph if reaches(part, part, set()))
    assert not cycles, f"import cycles through {cycles}: {graph}"
