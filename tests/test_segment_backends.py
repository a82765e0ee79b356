import numpy as np
import pytest
from PIL import Image

from shared_data import DEEPLAB, STATUE, need
from warpsky.segment.backends import BACKENDS, MaskFolder, find_deeplab_model, make_backend
from warpsky.segment.classes import ADE20K_NAMES, SKY, STATIC, TRANSIENT, ClassSets


def test_missing_deeplab_file_says_where_to_put_it(tmp_path, monkeypatch):
    monkeypatch.setenv("WARPSKY_MODEL_DIR", str(tmp_path / "models"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    with pytest.raises(FileNotFoundError, match=r"models/deeplabv3_mnv2_ade20k_default_1.tflite.*cache/warpsky/models.*WARPSKY_MODEL_DIR"):
        find_deeplab_model()
    with pytest.raises(FileNotFoundError, match="x.tflite does not exist"):
        find_deeplab_model(tmp_path / "x.tflite")
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "deeplabv3_mnv2_ade20k_default_1.tflite").write_bytes(b"")
    assert find_deeplab_model() == tmp_path / "models" / "deeplabv3_mnv2_ade20k_default_1.tflite"


def test_unknown_backend_lists_choices():
    with pytest.raises(ValueError, match="deeplab-ade20k, transformers, masks"):
        make_backend("lseg")
    assert BACKENDS == ("deeplab-ade20k", "transformers", "masks")


def test_deeplab_on_a_statue_photo():
    """Sky around the statue, the statue itself not sky (its foreground mask is a rough check)."""
    need(DEEPLAB)
    need(STATUE)
    name = "4297696789_56e24e1005_o.jpg"
    photo = np.asarray(Image.open(STATUE / "images" / name).convert("RGB"))
    fg = np.asarray(Image.open(STATUE / "masks" / name).convert("L")) > 127
    seg = make_backend("deeplab-ade20k", model=DEEPLAB.parent)
    ids = seg.semantic(photo)
    assert ids.shape == photo.shape[:2] and ids.min() >= 0 and ids.max() <= 150
    lab = seg(photo, name)
    assert (lab[fg] != SKY).mean() > 0.9
    assert (lab[~fg] == SKY).mean() > 0.85
    assert (ids[~fg] == ADE20K_NAMES.index("sky")).mean() > 0.85


def _tiny_segformer(tmp_path, winner):
    from transformers import SegformerConfig, SegformerForSemanticSegmentation, SegformerImageProcessor
    import torch

    id2label = {0: "wall", 1: "building, edifice", 2: "sky", 3: "person;individual"}
    cfg = SegformerConfig(num_encoder_blocks=2, depths=[1, 1], sr_ratios=[2, 1], hidden_sizes=[8, 16],
                          patch_sizes=[7, 3], strides=[4, 2], num_attention_heads=[1, 1], mlp_ratios=[2, 2],
                          decoder_hidden_size=16, num_labels=4, id2label=id2label,
                          label2id={v: k for k, v in id2label.items()})
    torch.manual_seed(0)
    model = SegformerForSemanticSegmentation(cfg)
    with torch.no_grad():  # a classifier that always picks `winner`, so the mapping is known
        model.decode_head.classifier.weight.zero_()
        model.decode_head.classifier.bias.copy_(torch.eye(4)[winner] * 5)
    folder = tmp_path / f"seg{winner}"
    model.save_pretrained(folder)
    SegformerImageProcessor(size={"height": 64, "width": 64}).save_pretrained(folder)
    return folder


@pytest.mark.parametrize("winner,expect", [(1, STATIC), (2, SKY), (3, TRANSIENT), (0, STATIC)])
def test_transformers_checkpoint_labels_and_size(tmp_path, winner, expect):
    pytest.importorskip("transformers")
    seg = make_backend("transformers", model=_tiny_segformer(tmp_path, winner))
    assert seg.id2name[1] == "building, edifice"
    photo = np.random.default_rng(0).integers(0, 256, (37, 53, 3), dtype=np.uint8)
    ids = seg.semantic(photo)
    assert ids.shape == (37, 53) and (ids == winner).all()
    lab = seg(photo, "p.jpg")
    assert lab.dtype == np.uint8 and (lab == expect).all()
    paper = make_backend("transformers", classes=ClassSets.preset("paper"), model=_tiny_segformer(tmp_path, 0))
    assert (paper(photo) == TRANSIENT).all()  # "wall" is static by default, not in the paper's set


def test_transformers_needs_a_checkpoint():
    with pytest.raises(ValueError, match="needs a checkpoint"):
        make_backend("transformers")


def test_mask_folder_formats(tmp_path):
    photo = np.zeros((6, 8, 3), np.uint8)
    (tmp_path / "pseudo").mkdir()
    lab = np.array([[0, 1, 2, 2]] * 3, np.uint8)
    Image.fromarray(lab).save(tmp_path / "pseudo" / "a.png")
    got = make_backend("masks", model=tmp_path / "pseudo")(photo, "a.jpg")  # found by stem, resized (nearest)
    np.testing.assert_array_equal(got, np.repeat(np.repeat(lab, 2, 0), 2, 1))

    (tmp_path / "ade").mkdir()
    Image.fromarray(np.array([[3, 2], [13, 5]], np.uint8)).save(tmp_path / "ade" / "a.png")
    got = MaskFolder(folder=tmp_path / "ade", format="ade20k")(np.zeros((2, 2, 3), np.uint8), "a.jpg")
    np.testing.assert_array_equal(got, [[SKY, STATIC], [TRANSIENT, STATIC]])

    (tmp_path / "bin").mkdir()
    sky = np.zeros((16, 16), np.uint8)
    sky[:8] = 255
    Image.fromarray(sky).save(tmp_path / "bin" / "a.jpg", quality=80)  # JPEG noise around 0 and 255
    got = MaskFolder(folder=tmp_path / "bin", format="sky-binary")(np.zeros((16, 16, 3), np.uint8), "a.png")
    assert (got[:7] == SKY).all() and (got[9:] == STATIC).all()

    with pytest.raises(FileNotFoundError, match=r"no mask for photo zz.jpg in .*pseudo"):
        make_backend("masks", model=tmp_path / "pseudo")(photo, "zz.jpg")
    Image.fromarray(np.full((6, 8), 9, np.uint8)).save(tmp_path / "pseudo" / "b.png")
    with pytest.raises(ValueError, match="b.png holds value 9"):
        make_backend("masks", model=tmp_path / "pseudo")(photo, "b.jpg")
    with pytest.raises(ValueError, match="uint8 \\[H,W,3\\]"):
        make_backend("masks", model=tmp_path / "pseudo")(photo[..., 0], "a.jpg")
