"""Output directories: written whole or not at all, never clobbered, replaced atomically."""

from __future__ import annotations

from pathlib import Path

import pytest

from empc_gen.errors import BuildError
from empc_gen.outdir import install_directory, staging_directory, write_directory


def test_output_directory_is_never_clobbered_or_half_written(tmp_path: Path) -> None:
    target = tmp_path / "out"
    target.mkdir()
    (target / "keep.txt").write_text("mine")
    with pytest.raises(BuildError, match="not an empty directory"):
        write_directory({"a.c": b"x"}, target)
    assert [p.name for p in target.iterdir()] == ["keep.txt"]
    with pytest.raises(BuildError, match="parent directory"):
        write_directory({"a.c": b"x"}, tmp_path / "missing" / "out")
    assert not (tmp_path / "missing").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_force_replaces_the_directory_whole(tmp_path: Path) -> None:
    target = write_directory({"old.c": b"old", "keep.h": b"x"}, tmp_path / "out")
    with pytest.raises(BuildError, match="not an empty directory"):
        write_directory({"new.c": b"new"}, target)
    write_directory({"new.c": b"new"}, target, force=True)
    assert sorted(p.name for p in target.iterdir()) == ["new.c"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]   # nothing left aside


def test_a_staging_directory_is_a_hidden_sibling_and_installs_by_rename(tmp_path: Path) -> None:
    target = tmp_path / "build"
    staging = staging_directory(target)
    assert staging.parent == tmp_path and staging.name.startswith(".build.")
    (staging / "a.c").write_text("a")
    assert install_directory(staging, target) == target and not staging.exists()
    assert (target / "a.c").read_text() == "a"
