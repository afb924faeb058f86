"""The version of empc-gen, in one place: the package, the generated C and the build files.

``pyproject.toml`` reads `__version__` from here; `VERSION` gives the same as integers,
which the generated header states as ``<NAME>_GENERATOR_VERSION_MAJOR`` and its siblings
so that firmware can check them at compile time.
"""

from __future__ import annotations

__version__ = "0.2.0"
VERSION: tuple[int, int, int] = tuple(int(part) for part in __version__.split("."))  # type: ignore[assignment]
