"""The editable install exposes warpsky and warpsky.kernels (shipped from kernels/)."""

from pathlib import Path

import pytest

import warpsky
import warpsky.kernels
from warpsky import cli

ROOT = Path(__file__).resolve().parents[1]


def test_imports_come_from_this_checkout():
    assert Path(warpsky.__file__).resolve().parent == ROOT / "warpsky"
    assert Path(warpsky.kernels.__file__).resolve().parent == ROOT / "kernels"
    assert callable(warpsky.rasterize)


def test_pyproject_lists_every_package():
    tomllib = pytest.importorskip("tomllib", reason="tomllib is in the standard library from Python 3.11")
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "warpsky").rglob("__init__.py")}
    assert found | {"warpsky.kernels"} == listed


def test_kernels_have_no_torch():
    for path in (ROOT / "kernels").glob("*.py"):
        assert "import torch" not in path.read_text(), f"{path.name} imports torch: kernels/ is Warp only"


def test_cli_lists_its_commands(capsys):
    try:
        cli.main(["--help"])
    except SystemExit as e:
        assert e.code == 0
    out = capsys.readouterr().out
    for name in cli.COMMANDS:
        assert name in out
