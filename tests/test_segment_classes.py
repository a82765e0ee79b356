import numpy as np
import pytest
from PIL import Image

from warpsky.segment.classes import (ADE20K_NAMES, PALETTE, SKY, STATIC, TRANSIENT, ClassSets, classify, colorize,
                                     lookup_table, save_label_map, split_masks)
from warpsky.segment.contact import contact_sheet


def ade(name):
    return ADE20K_NAMES.index(name)


def test_ade20k_ids_match_the_tflite_label_file():
    assert len(ADE20K_NAMES) == 151
    assert (ade("others"), ade("building"), ade("sky"), ade("tree"), ade("person"), ade("car")) == (0, 2, 3, 5, 13, 21)


def test_default_keeps_ground_and_trees_paper_does_not():
    ids = np.array([[ade("sky"), ade("building"), ade("tree"), ade("grass")],
                    [ade("person"), ade("car"), ade("others"), ade("sculpture")]])
    np.testing.assert_array_equal(classify(ids, ADE20K_NAMES),
                                  [[SKY, STATIC, STATIC, STATIC], [TRANSIENT, TRANSIENT, TRANSIENT, STATIC]])
    np.testing.assert_array_equal(classify(ids, ADE20K_NAMES, ClassSets.preset("paper")),
                                  [[SKY, STATIC, TRANSIENT, TRANSIENT], [TRANSIENT, TRANSIENT, TRANSIENT, TRANSIENT]])


def test_hugging_face_names_and_custom_sets():
    id2label = {0: "wall", 1: "building, edifice", 2: "sky", 3: "tree", 4: "person;individual;someone"}
    np.testing.assert_array_equal(lookup_table(id2label), [STATIC, STATIC, SKY, STATIC, TRANSIENT])
    custom = ClassSets.parse("sky=sky; static=building")
    np.testing.assert_array_equal(lookup_table(id2label, custom), [TRANSIENT, STATIC, SKY, TRANSIENT, TRANSIENT])
    with pytest.raises(ValueError, match="both sky and static"):
        ClassSets.parse("sky=sky;static=sky,building")
    with pytest.raises(ValueError, match="must look like"):
        ClassSets.parse("static:building")
    with pytest.raises(ValueError, match=r"label ids span \[0, 9\]"):
        classify(np.array([[0, 9]]), id2label)


def test_masks_colours_and_png_round_trip(tmp_path):
    lab = np.array([[0, 1, 2], [2, 2, 1]], np.uint8)
    sky, static, transient = split_masks(lab)
    assert sky.sum() == 3 and static.sum() == 2 and transient.sum() == 1
    assert colorize(lab)[0, 2].tolist() == list(PALETTE[SKY])
    save_label_map(tmp_path / "m.png", lab)
    with Image.open(tmp_path / "m.png") as im:
        assert im.mode == "P"
        np.testing.assert_array_equal(np.asarray(im), lab)
        assert im.convert("RGB").getpixel((0, 0)) == PALETTE[TRANSIENT]
    with pytest.raises(ValueError, match="found 7"):
        split_masks(np.array([[7]]))
    with pytest.raises(ValueError, match="found 7"):  # the 2-bit PNG would have written 3
        save_label_map(tmp_path / "bad.png", np.array([[0, 7]], np.uint8))
    assert not (tmp_path / "bad.png").exists()


def test_contact_sheet_layout(tmp_path):
    pics = [np.full((20, 30, 3), 200, np.uint8), np.zeros((20, 30, 3), np.uint8)]
    contact_sheet([pics] * 3, ["a", "b", "c"], ["photo", "masks"], tmp_path / "s.png", thumb_height=40, columns_of_rows=2)
    with Image.open(tmp_path / "s.png") as im:
        # 2 rows of 2 photos: width 2 * (2*60 + 3*4); height 2 * (40+14+4) + 2 * (14+4)
        assert im.size == (2 * (2 * 60 + 3 * 4), 2 * 58 + 36)
        assert im.convert("RGB").getpixel((4 + 60 + 4 + 10, 14 + 4 + 14 + 10)) == (0, 0, 0)
