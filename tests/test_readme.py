"""README.md is the front door: its Python quick start runs as written."""

from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

from conftest import REPO


@pytest.mark.slow
def test_readme_python_blocks_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Each ```python block of README.md, in a fresh directory holding examples/."""
    blocks = re.findall(r"```python\n(.*?)```", (REPO / "README.md").read_text(), re.S)
    assert len(blocks) >= 2
    os.symlink(REPO / "examples", tmp_path / "examples")
    monkeypatch.chdir(tmp_path)
    for block in blocks:
        exec(compile(block, "README.md", "exec"), {})
    assert (tmp_path / "empc_build" / "empc.h").is_file()
    assert (tmp_path / "controller" / "empc_cost.h").is_file()
