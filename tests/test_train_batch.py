"""Several photos a step (TrainConfig.batch_size): Adam's batch scaling and one batched step."""

import pytest
import torch

from warpsky.config import preset
from warpsky.run_folder import open_scene
from warpsky.train.distributed import World
from warpsky.train.gaussians import ADAM_EPS, batch_adam
from warpsky.train.loop import Trainer
from warpsky.train.photos import DrawOrder


def test_batch_adam_follows_the_square_root_rule():
    assert batch_adam(1) == (1.0, 1.0, (0.9, 0.999))  # exactly: one photo a step is unchanged
    lr, eps, (b1, b2) = batch_adam(4)
    assert (lr, eps) == (2.0, 0.5)
    assert b1 == pytest.approx(0.6, abs=1e-12) and b2 == pytest.approx(0.996, abs=1e-12)
    with pytest.raises(ValueError, match="batch_size.*at most 9"):
        batch_adam(10)


def test_a_step_draws_the_batch_and_scales_adam(synth_scene):
    cfg = preset("fast").replace(iterations=4, max_side=32, batch_size=4)
    trainer = Trainer(open_scene(synth_scene, cfg), cfg)
    one = Trainer(trainer.scene, cfg.replace(batch_size=1))
    means = trainer.optimizers["means"].param_groups[0]
    assert means["lr"] == pytest.approx(2 * one.optimizers["means"].param_groups[0]["lr"], rel=1e-12)
    assert means["eps"] == pytest.approx(ADAM_EPS / 2) and means["betas"] == batch_adam(4)[2]
    group = trainer.model_optimizer.param_groups[0]
    assert group["lr"] == pytest.approx(2 * cfg.train.lr_model) and group["eps"] == pytest.approx(0.5e-8)

    drawn = DrawOrder(trainer.train_ids, cfg.train.seed).peek(4)
    seen = []
    original = trainer.view
    trainer.view = lambda i: seen.append(i) or original(i)
    post = trainer.strategy.step_post_backward
    infos = []
    trainer.strategy.step_post_backward = lambda *a, **k: infos.extend(a[4]) or post(*a, **k)
    row = trainer.train_step()
    assert seen == drawn  # the four draws, in order
    assert trainer.draws.drawn == 4
    # the strategy got the four cameras: a Gaussian seen by k of them counted k visible steps
    assert [i["n_cameras"] for i in infos] == [4] * 4
    assert torch.equal(trainer.strategy_state["count"], sum((i["radii"] > 0).float() for i in infos))
    assert row["skipped"] == 0 and trainer.step == 1


def test_bad_batches_are_refused_by_name(synth_scene, tmp_path):
    with pytest.raises(ValueError, match="batch_size must be at most 9"):
        preset("fast").replace(batch_size=10)
    with pytest.raises(ValueError, match="batch_size must be >= 1"):
        preset("fast").replace(batch_size=0)
    with pytest.raises(ValueError, match=r"batch_size \(3\) must be a multiple of the number of processes \(2\)"):
        World(rank=1, size=2).share(3)
    assert World(rank=1, size=2).share(4) == slice(2, 4)


def test_derived_seeds_differ_in_every_part_within_32_bits():
    """torch's CPU generator keeps only a seed's low 32 bits: a shifted seed (the old rule of the
    batch jitter) gave every run seed the same rays; hashed seeds do not."""
    from warpsky.train.seeding import derived_seed

    seeds = {derived_seed(s, step, slot) for s in (7, 8) for step in (0, 1) for slot in (0, 1)}
    assert len(seeds) == 8 and all(0 <= s < 2**32 for s in seeds)
    assert derived_seed(7, 1, 0) == derived_seed(7, 1, 0)
    draws = {tuple(torch.rand(4, generator=torch.Generator().manual_seed(derived_seed(s, 0, 0))).tolist()) for s in (7, 8)}
    assert len(draws) == 2


def test_backward_from_the_loss_seed_is_that_of_the_batch_mean(synth_scene, monkeypatch):
    """Each photo's backward starts from ``Trainer.loss_seed`` (1 / B) instead of running the
    backward of its loss / B: two steps of a batch of 3 give the same parameters, networks
    included, bit for bit (the CPU's steps are deterministic)."""
    cfg = preset("fast").replace(iterations=4, max_side=32, batch_size=3)
    scene = open_scene(synth_scene, cfg)
    seeded, divided = Trainer(scene, cfg), Trainer(scene, cfg)
    assert seeded.loss_seed.shape == () and float(seeded.loss_seed) == pytest.approx(1 / 3, rel=1e-7)
    for _ in range(2):
        seeded.train_step()
    backward = torch.Tensor.backward

    def of_the_mean(self, gradient=None, *args, **kwargs):  # what the step did before the seed
        assert gradient is divided.loss_seed
        backward(self / cfg.train.batch_size, *args, **kwargs)

    monkeypatch.setattr(torch.Tensor, "backward", of_the_mean)
    for _ in range(2):
        divided.train_step()
    monkeypatch.undo()
    expected = dict(divided.model.named_parameters())
    assert {"means", "sh0"} < expected.keys() and len(expected) > 10  # the Gaussians and the networks
    for name, p in seeded.model.named_parameters():
        assert torch.equal(p, expected[name]), name


def test_a_batch_row_holds_the_means_of_its_photos(synth_scene, monkeypatch):
    """The step's row: each loss term and the PSNR is the mean over the batch's photos (summed
    on the device, divided by B on the host once read back)."""
    import warpsky.train.loop as loop

    cfg = preset("fast").replace(iterations=4, max_side=32, batch_size=3)
    trainer = Trainer(open_scene(synth_scene, cfg), cfg)
    terms, psnrs, loss, psnr = [], [], loop.sky_aware_loss, Trainer._supervised_psnr
    monkeypatch.setattr(loop, "sky_aware_loss", lambda *a, **k: terms.append(loss(*a, **k)) or terms[-1])
    monkeypatch.setattr(Trainer, "_supervised_psnr", lambda self, *a: psnrs.append(psnr(self, *a)) or psnrs[-1])
    row = trainer.train_step()
    assert len(terms) == len(psnrs) == 3
    for name in ("total", "l1", "dssim"):
        assert row[name] == pytest.approx(sum(float(t[name].detach()) for t in terms) / 3, rel=1e-12), name
    assert row["psnr"] == pytest.approx(sum(map(float, psnrs)) / 3, rel=1e-12)
