"""The package's version, its one source: ``pyproject.toml`` reads it (``[tool.setuptools.dynamic]``) without importing
the package, so this module stays a plain assignment."""

__version__ = "0.2.0"
