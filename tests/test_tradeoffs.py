"""tools/tradeoffs.py: the points file, the table in the doc and the plot (from fake points)."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

_PATH = Path(__file__).resolve().parents[1] / "tools" / "tradeoffs.py"
_spec = importlib.util.spec_from_file_location("tradeoffs", _PATH)
tradeoffs = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(tradeoffs)


def _point(scene, preset, device_name, wall, psnr):
    return {"scene": scene, "preset": preset, "device": "cpu", "device_name": device_name, "date": "2026-12-13 19:00",
            "iterations": 200, "max_side": 64, "gaussians": 3000, "train_seconds": wall - 2.0, "wall_seconds": wall,
            "psnr": psnr, "ssim": 0.8023, "render_fps": 10.49, "target": "truth/clean", "run": "r"}


POINTS = [_point("generated", "balanced", "CPU A", 1200.0, 20.5), _point("generated", "fast", "CPU A", 61.6, 19.328),
          _point("statue", "fast", "GPU B", 9.0, 18.0), _point("statue", "quality", "GPU B", 95.0, 23.25)]


def test_points_append_and_read_back(tmp_path):
    path = tmp_path / "points.jsonl"
    assert tradeoffs.read_points(path) == []
    for p in POINTS[:2]:
        tradeoffs.append_point(path, p)
    assert tradeoffs.read_points(path) == POINTS[:2]
    assert len(path.read_text().splitlines()) == 2
    assert list(tmp_path.iterdir()) == [path]  # no temporary file left


def test_table_rows_sorted_and_formatted():
    lines = tradeoffs.points_table(POINTS).splitlines()
    assert lines[0].startswith("| scene | preset | device | date (UTC) | iterations |")
    assert len(lines) == 2 + len(POINTS)
    # by scene, device, then iterations: fast before balanced
    assert lines[2] == ("| generated | fast | CPU A | 2026-12-13 19:00 | 200 | 64 | 3,000 | 60 | 62 | 19.33 | 0.802 "
                        "| - | 10.5 |")  # no common-size score in these points
    assert lines[3].split(" | ")[1:3] == ["balanced", "CPU A"] and "| 1,200 |" in lines[3]
    assert [row.split(" | ")[1] for row in lines[4:]] == ["fast", "quality"]


def test_marked_section_replaced_and_the_rest_kept():
    doc = f"# T\n\nbefore\n{tradeoffs.MARK_START}\nold table\n{tradeoffs.MARK_END}\nafter\n"
    out = tradeoffs.replace_marked(doc, "new\n")
    assert out == f"# T\n\nbefore\n{tradeoffs.MARK_START}\nnew\n{tradeoffs.MARK_END}\nafter\n"
    assert tradeoffs.replace_marked(out, "new\n") == out
    with pytest.raises(ValueError, match="markers"):
        tradeoffs.replace_marked("no markers", "x")


def test_plot_mode_writes_png_and_table(tmp_path):
    pytest.importorskip("matplotlib", reason="the plot needs the optional matplotlib (warpsky[plot])")
    points, image, doc = tmp_path / "p.jsonl", tmp_path / "img" / "t.png", tmp_path / "t.md"
    scored = [{**p, "common_side": 128, "psnr_common": p["psnr"] - 1.0} for p in POINTS[:2]]
    points.write_text("".join(json.dumps(p) + "\n" for p in scored + POINTS[2:]))
    doc.write_text(f"intro\n{tradeoffs.MARK_START}\n{tradeoffs.MARK_END}\n")
    assert tradeoffs.main(["--plot", "--points", str(points), "--image", str(image), "--doc", str(doc)]) == 0
    text = doc.read_text()
    assert text.startswith(f"intro\n{tradeoffs.MARK_START}\n| scene |")
    assert sum(line.startswith("|") for line in text.splitlines()) == 2 + len(POINTS)  # header, rule, rows
    pixels = np.asarray(Image.open(image).convert("RGB"))
    assert pixels.shape == (420, 1100, 3)  # two panels (two scenes), 11 x 4.2 inches at 100 dpi
    assert (pixels.std(axis=(0, 1)) > 10).all()  # drawn on, not a blank canvas
    assert sorted(q.name for q in image.parent.iterdir()) == ["t.png"]


def test_series_is_device_and_day_and_the_table_puts_later_days_first():
    a = _point("statue", "fast", "cpu A", 10.0, 20.0)
    b = {**_point("statue", "fast", "cpu A", 12.0, 21.0), "date": "2026-12-20 09:00"}
    assert tradeoffs.series(a) == "cpu A, 2026-12-13" and tradeoffs.series(b) == "cpu A, 2026-12-20"
    rows = tradeoffs.points_table([a, b]).splitlines()[2:]
    assert "2026-12-20" in rows[0] and "2026-12-13" in rows[1]


def test_device_name_of_the_cpu_names_its_cores():
    import os

    assert tradeoffs.device_name("cpu").endswith(f"({os.cpu_count()} cores)")


def test_rescore_adds_the_common_size_score_where_the_run_exists(synth_scene, tmp_path):
    from warpsky.config import preset
    from warpsky.eval import evaluate_run
    from warpsky.train.driver import train

    run = tmp_path / "run"
    train(synth_scene, run, preset("fast").replace(iterations=3, max_side=32), progress=False)
    points = tmp_path / "p.jsonl"
    kept = {**POINTS[0], "run": str(tmp_path / "gone")}
    points.write_text("".join(json.dumps(p) + "\n" for p in [{**POINTS[1], "run": str(run)}, kept]))
    assert tradeoffs.main(["--rescore", "--points", str(points), "--common-side", "48"]) == 0
    scored, same = tradeoffs.read_points(points)
    assert same == kept
    expected = evaluate_run(run, with_lpips=False, max_side=48)
    assert expected["image_size"] == [48, 36]
    assert scored == {**POINTS[1], "run": str(run), "common_side": 48, "psnr_common": round(expected["psnr"], 3)}
    row = tradeoffs.points_table([scored]).splitlines()[2]
    assert f"| {scored['psnr_common']:.2f} (48 px) |" in row
