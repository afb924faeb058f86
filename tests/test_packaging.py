"""The installed package (a wheel, not the checkout) finds its templates and runs."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from conftest import PAPER_TOML, REPO


@pytest.mark.slow
def test_wheel_install_finds_templates(tmp_path: Path) -> None:
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, src / name)
    for name in ("empc_gen", "templates"):
        shutil.copytree(REPO / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "-q", "-w", str(wheels), str(src)], check=True, capture_output=True)
    (wheel,) = wheels.glob("empc_gen-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    assert any(n.endswith("empc_gen/templates/info.txt.j2") for n in names)
    modules = {str(p.relative_to(REPO)) for p in (REPO / "empc_gen").rglob("*.py")}
    assert modules <= set(names), sorted(modules - set(names))  # every subpackage packaged

    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target",
                    str(site), str(wheel)], check=True, capture_output=True)
    shutil.rmtree(src)  # nothing may come from a source tree
    code = (
        "import empc_gen, empc_gen.cli as cli\n"
        "from importlib import resources\n"
        "print(empc_gen.__file__)\n"
        "print(resources.files('empc_gen.templates'))\n"
        f"assert cli.main(['info', {str(PAPER_TOML)!r}]) == 0\n"
        # a whole build: every stage's module and template (the target report too)
        f"raise SystemExit(cli.main(['build', {str(PAPER_TOML)!r}, '-o', 'out']))\n"
    )
    env = {**os.environ, "PYTHONPATH": str(site)}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=tmp_path, env=env)
    assert proc.returncode == 0, proc.stderr
    module_file, templates_dir, *rest = proc.stdout.splitlines()
    assert module_file.startswith(str(site))
    assert templates_dir.startswith(str(site))
    assert any("theta in R^12" in line for line in rest)
    assert {p.name for p in (tmp_path / "out").iterdir()} >= {"empc.h", "empc_internal.h",
                                                             "empc.c", "report.json"}
