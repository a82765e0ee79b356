"""tools/validation_scene.py: a scene without the test photos, some training photos held out."""

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from warpsky.data.scene import Scene

_PATH = Path(__file__).resolve().parents[1] / "tools" / "validation_scene.py"
_spec = importlib.util.spec_from_file_location("validation_scene", _PATH)
validation = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(validation)


def test_the_test_photos_are_left_out_and_every_kth_training_photo_held_out(synth_scene, tmp_path):
    src = Scene.load(synth_scene)
    train = sorted(src.views[i].name for i in src.indices("train"))
    test = sorted(src.views[i].name for i in src.indices("test"))
    assert len(train) == 8 and len(test) == 2  # the fixture: 10 photos, every 5th a test photo
    record = validation.validation_scene(synth_scene, tmp_path / "val", every=3)
    out = Scene.load(tmp_path / "val")
    names = sorted(v.name for v in out.views)
    assert names == train  # no test photo of the source
    held = sorted(out.views[i].name for i in out.indices("test"))
    assert held == [train[0], train[3], train[6]] == record["held_out"]
    assert sorted(out.views[i].name for i in out.indices("train")) == sorted(set(train) - set(held))
    assert record["train"] == 5 and record["test_photos_left_out"] == 2 and record["every"] == 3
    assert json.loads((tmp_path / "val" / "validation.json").read_text()) == record
    for v, w in ((v, next(w for w in src.views if w.name == v.name)) for v in out.views):  # same poses and photos
        assert (v.viewmat == w.viewmat).all() and v.image_path.resolve() == w.image_path.resolve()
    assert out.has_masks
    # the model loses the test photos' observations, and the points that too few other photos see
    kept = {tuple(p) for p in src.points.tolist()}
    assert 0 < len(out.points) <= len(src.points) and all(tuple(p) in kept for p in out.points.tolist())


def test_too_few_training_photos_and_an_existing_folder_are_refused(synth_scene, tmp_path):
    from warpsky.synth.generate import SynthConfig, generate

    two = generate(tmp_path / "two", SynthConfig(photos=2, size=16, points=50, test_every=2))  # one training photo
    with pytest.raises(ValueError, match="has 1 training photo"):
        validation.validation_scene(two, tmp_path / "val", every=2)
    assert not (tmp_path / "val").exists()
    (tmp_path / "taken").mkdir()
    proc = subprocess.run([sys.executable, str(_PATH), str(synth_scene), str(tmp_path / "taken")], capture_output=True, text=True)
    assert proc.returncode == 2 and f"error: {tmp_path / 'taken'} exists" in proc.stderr
    assert list((tmp_path / "taken").iterdir()) == []
