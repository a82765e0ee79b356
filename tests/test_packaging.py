"""The editable install exposes warpsky and warpsky.kernels (shipped from kernels/), the
repository root holds only what the design fixes, and kernels/ stays Warp only."""

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import warpsky
import warpsky.kernels
from warpsky import cli

ROOT = Path(__file__).resolve().parents[1]

#: what may be tracked at the repository root (the design card's top level, plus build and CI files).
ALLOWED_TOP_LEVEL = {
    ".ci", ".gitignore", "Makefile", "README.md", "constraints-ci.txt", "docs", "kernels", "pyproject.toml",
    "tests", "tools", "warpsky",
}


def tracked_top_level(root: Path) -> set[str]:
    """First path components of every file git tracks under ``root``."""
    out = subprocess.run(["git", "-C", str(root), "ls-files", "-z"], capture_output=True, check=True).stdout
    return {name.split("/", 1)[0] for name in out.decode().split("\0") if name}


def test_imports_come_from_this_checkout():
    assert Path(warpsky.__file__).resolve().parent == ROOT / "warpsky"
    assert Path(warpsky.kernels.__file__).resolve().parent == ROOT / "kernels"
    assert callable(warpsky.rasterize)


def test_pyproject_lists_every_package():
    tomllib = pytest.importorskip("tomllib", reason="tomllib is in the standard library from Python 3.11")
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "warpsky").rglob("__init__.py")}
    assert found | {"warpsky.kernels"} == listed


def test_root_holds_only_the_allowed_entries():
    if not (ROOT / ".git").exists():
        pytest.skip("not a git checkout: no tracked-file list to check")
    assert tracked_top_level(ROOT) - ALLOWED_TOP_LEVEL == set()


def imported_modules(source: str) -> set[str]:
    """Top-level names of every module that ``source`` imports (``import a.b``, ``from a import b``),
    relative imports left out."""
    names = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            names |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def test_import_scan_sees_every_form():
    source = "import os\nimport torch as t\nfrom torch import nn\ndef f():\n    import torch.nn.functional\nfrom . import x\n"
    assert imported_modules(source) == {"os", "torch"}


def test_kernels_have_no_torch():
    for path in sorted((ROOT / "kernels").glob("*.py")):
        assert "torch" not in imported_modules(path.read_text()), f"{path.name} imports torch: kernels/ is Warp only"


def test_cli_help_lists_its_commands(capsys):
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    for name in cli.COMMANDS:
        assert name in out


def test_source_folder_without_kernels_names_the_cause(tmp_path):
    """warpsky's source folder imported in place of the package (``python -m warpsky`` in a
    checkout's root with a non-editable install): an ImportError naming the folder and the way
    out at ``import warpsky``, not a bare "No module named 'warpsky.kernels'" from the first kernel
    import. Python runs without site-packages (-S), so no install can supply warpsky.kernels."""
    shutil.copytree(ROOT / "warpsky", tmp_path / "warpsky", ignore=shutil.ignore_patterns("__pycache__"))
    done = subprocess.run([sys.executable, "-S", "-c", "import warpsky"], cwd=tmp_path, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 1
    message = done.stderr.strip().splitlines()[-1]
    assert message.startswith(f"ImportError: warpsky was imported from {(tmp_path / 'warpsky').resolve()}, "
                              "a source folder without warpsky.kernels")
    assert "pip install -e ." in message
