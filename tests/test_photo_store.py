"""The photo store: the tensors a training step receives are bit for bit those of decoding each
photo to float32 on the host (as the trainer did when it kept every view on the device), the
draws it prefetches are the trainer's, and its caches stay within their bounds."""

import numpy as np
import pytest
import torch
from PIL import Image

from warpsky.data.images import load_image_uint8, to_unit_float
from warpsky.config import preset
from warpsky.run_folder import open_scene
from warpsky.train.loop import Trainer
from warpsky.train.photos import PREFETCH, DrawOrder, PhotoStore
from warpsky.train.seeding import derived_seed


def decoded_on_host(scene, i: int, device, masks: bool) -> dict:
    """View ``i`` as the trainer made it before the store: the Scene's float32 photo and bool
    masks, moved to the device."""
    item = scene[i]
    v = {k: item[k] for k in ("name", "width", "height")}
    v.update({k: item[k].to(device) for k in ("image", "viewmat", "K")})
    if masks:
        v.update({k: item[k].to(device, torch.float32) for k in ("sky", "static", "transient")})
    return v


def assert_same_view(got: dict, expected: dict) -> None:
    assert set(got) == set(expected)
    for k, e in expected.items():
        if torch.is_tensor(e):
            assert got[k].dtype == e.dtype and got[k].shape == e.shape and got[k].device == e.device, k
            assert torch.equal(got[k], e), k  # bit for bit
        else:
            assert got[k] == e, k


def test_bytes_to_floats_match_the_host_division_for_every_byte(device):
    every = torch.arange(256, dtype=torch.uint8)
    expected = torch.from_numpy(np.arange(256, dtype=np.uint8).astype(np.float32) / 255.0)  # the old decoding
    got = to_unit_float(every.to(device)).cpu()
    assert got.dtype == torch.float32 and torch.equal(got, expected)
    assert float(got[0]) == 0.0 and float(got[255]) == 1.0
    with pytest.raises(TypeError, match="uint8"):
        to_unit_float(torch.zeros(2))


def test_uint8_photo_is_the_float_photo_times_255(tmp_path):
    rgb = np.random.default_rng(0).integers(0, 256, (30, 40, 3), dtype=np.uint8)
    Image.fromarray(rgb).save(tmp_path / "p.png")
    assert np.array_equal(load_image_uint8(tmp_path / "p.png"), rgb)
    assert load_image_uint8(tmp_path / "p.png", (20, 15)).shape == (15, 20, 3)


@pytest.mark.parametrize("masks", [True, False])
def test_every_view_equals_the_host_decoded_one(synth_scene, device, masks):
    scene = open_scene(synth_scene, preset("fast"))
    store = PhotoStore(scene, device, masks=masks)
    for i in range(len(scene)):
        assert_same_view(store.view(i), decoded_on_host(scene, i, device, masks))


def test_draws_visit_every_view_once_per_epoch_and_can_be_read_ahead():
    ids = [3, 5, 8, 13, 21]
    order = DrawOrder(ids, seed=7)
    ahead = order.peek(12)
    assert order.drawn == 0 and order.peek(12) == ahead
    assert order.take(4) + order.take(8) == ahead and order.drawn == 12
    for start in (0, 5):  # each epoch is a permutation of the ids
        assert sorted(ahead[start:start + 5]) == ids
    assert ahead[:5] != ahead[5:10]  # shuffled anew each epoch
    # the epoch's order comes from the seed and the epoch's number only
    g = torch.Generator().manual_seed(derived_seed(7, 1))
    assert ahead[5:10] == [ids[int(k)] for k in torch.randperm(5, generator=g)]
    assert DrawOrder(ids, seed=7, drawn=6).peek(3) == ahead[6:9]
    assert DrawOrder(ids, seed=8).peek(5) != ahead[:5]
    with pytest.raises(ValueError, match="no training views"):
        DrawOrder([], seed=0)


def test_training_steps_receive_the_same_tensors_with_small_caches(synth_scene, device):
    """Twelve steps with a host cache of 7 views and a device cache of 2 (so photos leave both
    and are decoded again) give the step the tensors of the host-decoded views, in the draws'
    order, and the same parameters as a trainer fed those views directly. On CUDA the blend
    backward adds each block's gradient sums atomically, in no fixed order, so two identical
    trainers part in the last bits after their first update (measured on an H100, 2026-12-15):
    there the first step's row (its forward, before any update) must be equal, the later ones
    and the parameters are compared on the CPU only."""
    cfg = preset("fast").replace(iterations=12)
    scene = open_scene(synth_scene, cfg)
    per_view_mb = max(v.width * v.height * 4 for v in scene.views) / 2**20
    trainer = Trainer(scene, cfg, device)
    trainer.photos = PhotoStore(scene, trainer.device, masks=True, host_cache_mb=2 * per_view_mb, device_views=2,
                                workers=1)
    assert trainer.photos.host_capacity == PREFETCH + 1 + 2  # the least it keeps: prefetched, in flight, in use
    reference = Trainer(scene, cfg, device)
    reference.view = lambda i: decoded_on_host(scene, i, reference.device, masks=True)
    received, store_view = [], trainer.view
    trainer.view = lambda i: received.append((i, store_view(i))) or received[-1][1]
    draws = DrawOrder(trainer.train_ids, cfg.train.seed).peek(12)
    deterministic = trainer.device.type == "cpu"
    for step in range(12):
        row, expected_row = trainer.train_step(), reference.train_step()
        if step == 0 or deterministic:
            assert row == expected_row
        assert len(trainer.photos._host) <= trainer.photos.host_capacity
        assert len(trainer.photos._device) <= 2
    assert [i for i, _ in received] == draws
    for i, v in received:
        assert_same_view(v, decoded_on_host(scene, i, trainer.device, masks=True))
    for k, p in trainer.model.params.items():
        assert not deterministic or torch.equal(p, reference.model.params[k]), k
    assert trainer.photos.decoded > len(set(draws))  # 8 training photos, 7 kept: some left and came back
    assert trainer.photos.host_nbytes() == 7 * per_view_mb * 2**20
    # float32 photo and 3 masks (24 bytes a pixel), viewmat and K, of the 2 views on the device
    assert trainer.photos.device_nbytes() == sum(v.width * v.height * 24 + 100 for v in scene.views[:2])


def test_the_host_cache_holds_every_view_or_only_what_the_prefetch_needs(synth_scene):
    scene = open_scene(synth_scene, preset("fast"))
    per_view_mb = max(v.width * v.height * 4 for v in scene.views) / 2**20
    assert PhotoStore(scene, "cpu", masks=True, host_cache_mb=len(scene) * per_view_mb).host_capacity == len(scene)
    # one view short of the scene: a partial cache would rarely hit under epoch draws
    part = PhotoStore(scene, "cpu", masks=True, host_cache_mb=(len(scene) - 1) * per_view_mb, workers=1)
    assert len(scene) > PREFETCH + 1 + 2 and part.host_capacity == PREFETCH + 1 + 2
    assert part._slab.numel() == part.host_capacity * part.slot_bytes


def test_a_missing_photo_is_named(synth_scene, tmp_path):
    import shutil

    copy = tmp_path / "scene"
    shutil.copytree(synth_scene, copy)
    scene = open_scene(copy, preset("fast"))
    store = PhotoStore(scene, "cpu", masks=True)
    scene.views[1].image_path.unlink()
    store.prefetch([1])
    with pytest.raises(FileNotFoundError, match=scene.views[1].name):
        store.view(1)
    with pytest.raises(ValueError, match="device_views"):
        PhotoStore(scene, "cpu", masks=True, device_views=1)
