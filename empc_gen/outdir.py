"""Build directories written whole or not at all: refuse a clobber, stage, rename into place.

Every command that writes a directory (``empc-gen build``, ``sim``, ``sweep``) checks its
output path first (`require_fresh_directory`), writes into a temporary sibling
(`staging_directory`) and renames it into place when everything succeeded
(`install_directory`), so a failure leaves nothing behind and ``--force`` never leaves a
mix of old and new files.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from empc_gen.errors import BuildError


def require_fresh_directory(directory: str | Path, *, force: bool = False) -> Path:
    """Refuse an output path that exists and is not an empty directory (never clobber).

    With ``force`` an existing directory is accepted: `install_directory` replaces it.
    """
    target = Path(directory)
    if target.exists() and not target.is_dir():
        raise BuildError(f"{target}: exists and is not a directory")
    if target.exists() and any(target.iterdir()) and not force:
        raise BuildError(f"{target}: exists and is not an empty directory; choose a new one "
                         f"or pass --force to replace it")
    parent = target.resolve().parent
    if not parent.is_dir():
        raise BuildError(f"{target}: parent directory {parent} does not exist")
    return target


def staging_directory(target: Path) -> Path:
    """Return a new temporary sibling of ``target`` to build the output in."""
    parent = target.resolve().parent
    try:
        return Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=parent))
    except OSError as exc:
        raise BuildError(f"{target}: cannot write in {parent} ({exc.strerror})") from None


def install_directory(staging: Path, target: Path) -> Path:
    """Move a finished staging directory to ``target``, replacing what was there.

    Each step is a rename on one filesystem: the old directory is moved aside first and
    removed only once the new one is in place, so ``target`` never holds a mix.
    """
    aside = None
    try:
        if target.exists():
            aside = Path(tempfile.mkdtemp(prefix=f".{target.name}.old.",
                                          dir=target.resolve().parent))
            os.replace(target, aside / target.name)
        os.replace(staging, target)
    except OSError as exc:
        if aside is not None and not target.exists():
            os.replace(aside / target.name, target)
        shutil.rmtree(staging, ignore_errors=True)
        raise BuildError(f"{target}: cannot write ({exc.strerror})") from None
    finally:
        if aside is not None:
            shutil.rmtree(aside, ignore_errors=True)
    return target


def write_directory(files: dict[str, bytes], directory: str | Path, *,
                    force: bool = False) -> Path:
    """Write files into a directory atomically: all of them, or nothing.

    The files are written into a temporary sibling directory, which is renamed into
    place; an existing non-empty directory is refused unless ``force``.
    """
    target = require_fresh_directory(directory, force=force)
    staging = staging_directory(target)
    try:
        for name, data in files.items():
            (staging / name).parent.mkdir(parents=True, exist_ok=True)
            (staging / name).write_bytes(data)
    except OSError as exc:
        shutil.rmtree(staging, ignore_errors=True)
        raise BuildError(f"{target}: cannot write ({exc.strerror})") from None
    return install_directory(staging, target)
