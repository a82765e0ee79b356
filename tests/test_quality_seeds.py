"""tools/quality_seeds.py: variants x seeds trained side by side, scored, one table."""

import importlib.util
import json
import sys
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[1] / "tools" / "quality_seeds.py"
_spec = importlib.util.spec_from_file_location("quality_seeds", _PATH)
qs = importlib.util.module_from_spec(_spec)
sys.modules["quality_seeds"] = qs  # its dataclass looks its module up there
_spec.loader.exec_module(qs)


def test_variants_parse_with_their_scene_and_flags(tmp_path):
    assert qs.parse_variant("now:", "S") == ("now", "S", [])
    assert qs.parse_variant("tc:@/x/y --appearance-crop 1.0", "S") == ("tc", "/x/y", ["--appearance-crop", "1.0"])
    runs = qs.plan("S", ["a:--baseline", "b_2:"], [3, 4], tmp_path, ["--preset", "fast"])
    assert [(r.variant, r.seed, r.folder.name, r.flags, r.baseline) for r in runs] == [
        ("a", 3, "a-s3", ("--preset", "fast", "--baseline"), True), ("a", 4, "a-s4", ("--preset", "fast", "--baseline"), True),
        ("b_2", 3, "b_2-s3", ("--preset", "fast"), False), ("b_2", 4, "b_2-s4", ("--preset", "fast"), False)]
    for bad in ("nocolon", ":--x", "a b:--x"):
        with pytest.raises(ValueError, match="NAME:FLAGS"):
            qs.parse_variant(bad, "S")
    with pytest.raises(ValueError, match="given twice"):
        qs.plan("S", ["a:", "a:--baseline"], [0], tmp_path, [])


def test_two_variants_train_side_by_side_and_the_table_holds_their_reports(synth_scene, tmp_path, capsys):
    work = tmp_path / "w"
    argv = [str(synth_scene), "--work", str(work), "--seeds", "1", "--device", "cpu", "--parallel", "2", "--fit", "2",
            "--train-args", "--preset fast --iterations 3 --max-side 32 --no-auto",
            "--variant", "m:", "--variant", "b:--baseline"]
    assert qs.main(argv) == 0
    for name in ("m-s1", "b-s1"):
        config = json.loads((work / name / "config.json").read_text())
        assert config["train"]["seed"] == 1 and config["train"]["iterations"] == 3
    assert (work / "m-s1" / "eval_half_fit2.json").is_file() and not (work / "b-s1" / "eval_half_fit2.json").exists()
    text = (work / "table.md").read_text()
    assert text == capsys.readouterr().out
    full = json.loads((work / "m-s1" / "eval.json").read_text())["psnr"]
    half = json.loads((work / "m-s1" / "eval_half.json").read_text())["psnr"]
    fitted = json.loads((work / "m-s1" / "eval_half_fit2.json").read_text())["psnr"]
    lines = text.splitlines()
    m_row = next(l for l in lines if l.startswith("| m-s1 |")).split(" | ")
    assert m_row[1:5] == [f"{full:.2f}", m_row[2], f"{half:.2f}", f"{fitted:.2f}"]
    assert next(l for l in lines if l.startswith("| b-s1 |")).split(" | ")[4] == "-"  # no fit for the baseline
    assert "| **m, mean of 1** | " + f"{full:.2f}" in text and "| **b, mean of 1** |" in text
    # a scored run is scored again, not retrained
    before = (work / "b-s1" / "metrics.jsonl").read_text()
    (work / "b-s1" / "eval_half.json").unlink()
    assert qs.main(argv[:-4] + ["--fit", "0", "--variant", "b:--baseline"]) == 0
    assert (work / "b-s1" / "metrics.jsonl").read_text() == before and (work / "b-s1" / "eval_half.json").is_file()
