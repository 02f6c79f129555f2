"""
The stored reference comparisons (``benchmarks/reference/*.json`` in the repository), shipped in the wheel as the
package data ``sb3_course/compare/references`` so that ``sb3-course compare --check cartpole_pg`` works from an
installed package too. The figures and commands behind each one are in docs/benchmarks.md.
"""

import importlib.resources
from pathlib import Path


def shipped_references() -> dict[str, Path]:
    """
    :return: the name of each shipped reference (``"cartpole_pg"``, ...) and its file
    """
    # a path on disk (in a source checkout, resolved through the link to benchmarks/reference)
    folder = Path(str(importlib.resources.files("sb3_course.compare") / "references")).resolve()
    return {path.stem: path for path in sorted(folder.glob("*.json"))}


def reference_file(value: str) -> Path | None:
    """
    The file ``--check VALUE`` names: a path to a comparison's ``compare.json``, or the name of a shipped reference.

    :param value: a path, or a name of :func:`shipped_references` (with or without ``.json``)
    :return: the file, or None when ``value`` is neither
    """
    if Path(value).is_file():
        return Path(value)
    return shipped_references().get(value.removesuffix(".json"))
