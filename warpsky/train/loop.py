"""The trainer: a :class:`~warpsky.model.SplatModel` plus its optimisers, the density-control
strategy and the step guard, one readable step at a time.

One step (:meth:`Trainer.train_step`):

1. pick ``TrainConfig.batch_size`` training photos (seeded generator, one draw each, in order);
   a process of a distributed run (:mod:`warpsky.train.distributed`) takes its share of them;
   for each of its photos:
2. encode its appearance from the photo and its sky / static masks (l_s, l_b, l_sf, C_sky),
   or from a random window of their columns (``TrainConfig.appearance_crop``);
3. render it (:meth:`SplatModel.render <warpsky.model.SplatModel.render>`; with ``lr_pose`` > 0
   under its camera's learnt correction, :meth:`Trainer.posed_view`): the appearance
   MLP's colour residual baked into the Gaussians' SH DC term, rasterized (no host syncs for
   input checks) with no background, composed with the sky looked up along jittered pixel rays
   (without a sky module: over the learned background colour,
   :class:`~warpsky.models.LearnedBackground`). The sky colour match of step 2 looks the sky up
   along those same rays and the render composes over that lookup (``keep_sky``), one lookup a
   step; under pose refinement the render's rays are the corrected camera's, so the match looks
   up along the pixel centres of the photo's camera and the render along its own rays;
4. losses (:func:`warpsky.losses.sky_aware_loss`) divided by the batch size, backward (the
   gradients add up to those of the batch mean), run on this thread
   (``torch.autograd.set_multithreading_enabled(False)``), not handed to torch's CUDA worker
   thread: the hand-off and the worker's own ops cost the host more than the backward's ops
   here (in-process A/B on an H200, 2026-12-25: steps 11-13 % shorter for the baseline, 4-11 %
   for the method; docs/benchmarks.md, seventh round);

then (gradients and loss terms summed over the processes) one Adam step per parameter, one
for the networks and one for the pose corrections (when refined), then the density-control
strategy with every photo's screen-space gradients.

The plain 3DGS baseline (``TrainConfig.baseline``) runs the same step with no networks: no
appearance, no sky (black background) and no masks (every pixel supervises). Masks only
(``ModelConfig.appearance_model`` off) keeps the masks and the sky or background but models no
appearance: step 2 reads no photo and step 3 bakes nothing into the colours.
"""

from __future__ import annotations

import contextlib
import copy
import random
import warnings

import torch

from warpsky.config import STRATEGY_FIELDS, RunConfig
from warpsky.data.scene import Scene, SceneError
from warpsky.losses import sky_aware_loss
from warpsky.metrics import psnr_tensor
from warpsky.model import SplatModel, scene_near_plane, training_extent
from warpsky.models import SkyAwareModel
from warpsky.strategy import DefaultStrategy

from .gaussians import batch_adam, exponential_lr, init_gaussians, make_optimizers, step_adams
from .distributed import World
from . import graphs as graph_capture
from .guard import StepGuard, TrainingDiverged
from .photos import PREFETCH, DrawOrder, PhotoStore
from .poses import PoseRefiner
from .seeding import derived_seed


class Trainer:
    """All training state of one run on one device (see the module doc): ``model`` (the
    :class:`~warpsky.model.SplatModel` being trained), one Adam per Gaussian parameter
    (``optimizers``), one for the networks (``model_optimizer``, None for plain 3DGS), the
    density-control ``strategy`` and its state, the step ``guard``, the step and the RNGs.

    ``scene`` is a loaded :class:`~warpsky.data.Scene` (views at training size), ``cfg`` the run
    configuration. Photos stay on the host as bytes and reach ``device`` a view at a time
    (:class:`~warpsky.train.photos.PhotoStore`). ``world``: this process's place in a
    distributed run (:mod:`warpsky.train.distributed`; default: the only process).
    """

    def __init__(self, scene: Scene, cfg: RunConfig, device: str | torch.device = "cpu", world: World = World()):
        self.scene, self.cfg, self.device, self.world = scene, cfg, torch.device(device), world
        t = cfg.train
        self.share = world.share(t.batch_size)  # this process's slots of each step's batch...
        self.slots = list(range(t.batch_size))[self.share]  # ...as their indices
        self.lr_factor = batch_adam(t.batch_size)[0]
        self.train_ids = scene.indices("train")
        if not self.train_ids:
            raise SceneError(f"scene {scene.root} has no training photos")
        self.pose_rows = {i: row for row, i in enumerate(self.train_ids)}  # view -> row of the pose corrections
        self.needs_masks = not t.baseline
        if self.needs_masks and not scene.has_masks:
            missing = next(v.name for v in scene.views if v.mask_path is None)
            raise SceneError(
                f"scene {scene.root} has no label map for {missing} in masks/; the sky-aware method needs pseudo "
                "masks: run `warpsky prepare` on it, or train the plain baseline with --baseline"
            )
        if cfg.loss.mutual_distillation and not cfg.model.appearance_model:
            raise ValueError("LossConfig.mutual_distillation needs the photo encoders: with ModelConfig.appearance_model "
                             "off turn it off too (warpsky.config.with_choices does both)")
        torch.manual_seed(t.seed)  # network initialisation
        networks = None if t.baseline else SkyAwareModel(cfg.model).to(self.device)
        self.extent = training_extent(scene)
        points = scene.points.to(self.device)
        features = networks.init_features(points) if networks is not None else None
        params = init_gaussians(points, scene.colors, t.sh_degree, t.init_opacity, features)
        self.model = SplatModel(params, networks, sh_degree=0, near_plane=scene_near_plane(scene))
        self.optimizers = make_optimizers(self.model.params, self.gaussian_lrs(0), t.batch_size)
        self.model_optimizer = self._make_model_optimizer()
        #: each group's rate at step 0, which model_lrs decays (read before any step or checkpoint sets them)
        self.model_base_lrs = [g["lr"] for g in self.model_optimizer.param_groups] if self.model_optimizer else []
        self.poses, self.pose_optimizer = self._make_poses()
        #: the networks' and the pose corrections' parameters by name: the same tensors for the
        #: whole run (checkpoints and rollbacks load into them), so listed once
        self._lasting_named = [*(networks.named_parameters() if networks is not None else ()),
                               *([("pose_delta", self.poses.delta)] if self.poses is not None else [])]
        self.strategy = DefaultStrategy(scene_scale=self.extent, **{k: getattr(t, k) for k in STRATEGY_FIELDS})
        self.strategy_state = self.strategy.initialize_state(self.model.params)
        self.step = 0
        self.train_seconds = 0.0
        #: the networks' CUDA graphs for the step's appearance (warpsky.train.graphs), captured
        #: before the photo store starts its threads; {}: the eager modules
        self.graphs = self._capture_graphs()
        self.draws = DrawOrder(self.train_ids, t.seed)
        self.generator = torch.Generator(self.device).manual_seed(t.seed + 1)  # ray jitter, split samples
        self.photos = PhotoStore(scene, self.device, masks=self.needs_masks)
        self.guard = StepGuard()
        #: d (batch mean) / d (one photo's total loss), 0-d: backward starts from it, so no
        #: division by the batch size and its backward run a photo (the same value as 1 / B's)
        self.loss_seed = torch.ones((), device=self.device) / t.batch_size
        self._last_good: dict | None = None  # in-memory snapshot the guard rolls back to

    # ------------------------------------------------------------------ pieces

    @property
    def step(self) -> int:
        """Steps taken. Setting it also sets the model's active SH degree
        (:meth:`~warpsky.config.TrainConfig.sh_degree_at`)."""
        return self._step

    @step.setter
    def step(self, value: int) -> None:
        self._step = int(value)
        self.model.sh_degree = self.cfg.train.sh_degree_at(self._step)

    def _make_model_optimizer(self) -> torch.optim.Adam | None:
        networks = self.model.networks
        if networks is None:
            return None
        t = self.cfg.train
        named = list(networks.named_parameters())
        texels = [p for n, p in named if n == "sky.implicit"]
        background = [p for n, p in named if n.startswith("background.")]
        rest = [p for n, p in named if n != "sky.implicit" and not n.startswith("background.")]
        # the background's group comes last, so a checkpoint from before it lacks only that group
        lr_model, lr_texels = t.lr_model * self.lr_factor, t.lr_sky_texels * self.lr_factor
        groups = [{"params": rest, "lr": lr_model}] + ([{"params": texels, "lr": lr_texels}] if texels else [])
        _, eps_factor, betas = batch_adam(t.batch_size)
        return torch.optim.Adam(groups + ([{"params": background, "lr": lr_model}] if background else []),
                                eps=1e-8 * eps_factor, betas=betas, fused=True)

    def _capture_graphs(self) -> dict:
        """:func:`~warpsky.train.graphs.capture_parts` of the networks where they apply: on
        CUDA, with ``TrainConfig.cuda_graphs``, and when this process renders one photo a step
        (each graph replayed once between optimiser steps, as that module requires); else {}."""
        t, networks = self.cfg.train, self.model.networks
        if networks is None or not t.cuda_graphs or not graph_capture.captures_on(self.device):
            return {}
        if len(self.slots) != 1:
            return {}
        try:
            views = [self.scene.views[i] for i in self.train_ids]
            canvas = (max(v.height for v in views), max(v.width for v in views))
            return graph_capture.capture_parts(networks, canvas=canvas, tv=self.cfg.loss.tv)
        except RuntimeError as e:  # a torch or driver that cannot capture: the step runs them eager
            warnings.warn(f"CUDA graph capture of the networks failed ({e}); their modules run eager "
                          "(--no-cuda-graphs skips the attempt)", RuntimeWarning, stacklevel=2)
            return {}

    def _prepare_mlp_graph(self) -> None:
        """Keep the appearance MLP's graph (:class:`~warpsky.train.graphs.MLPGraphs`) fitting
        this step's number of Gaussians: where it does not (the first step, and after a refine
        that outgrew it or pruned it below half), capture it at their
        :meth:`~warpsky.train.graphs.MLPGraphs.capacity`, once the photo store's decodes have
        settled (no other thread on the device during a capture); a failed capture warns and
        leaves the MLP eager for the run."""
        mlp = self.graphs.get("baked_dc")
        n = self.model.num_gaussians
        if mlp is None or mlp.fits(n):
            return
        self.photos.settle()
        try:
            mlp.capture(mlp.capacity(n))
        except RuntimeError as e:
            warnings.warn(f"CUDA graph capture of the appearance MLP failed ({e}); it runs eager (--no-cuda-graphs "
                          "skips the attempt)", RuntimeWarning, stacklevel=3)
            del self.graphs["baked_dc"]

    def _make_poses(self) -> tuple[PoseRefiner | None, torch.optim.Adam | None]:
        """The training photos' pose corrections and their Adam (None, None with lr_pose 0)."""
        t = self.cfg.train
        if t.lr_pose == 0:
            return None, None
        poses = PoseRefiner(len(self.train_ids), self.extent).to(self.device)
        _, eps_factor, betas = batch_adam(t.batch_size)
        return poses, torch.optim.Adam(poses.parameters(), lr=t.lr_pose * self.lr_factor, eps=1e-8 * eps_factor,
                                       betas=betas, fused=True)

    def gaussian_lrs(self, step: int) -> dict[str, float]:
        """Learning rate of each Gaussian parameter at ``step`` (means decay, scaled by the extent),
        times sqrt(batch size) (:func:`~warpsky.train.gaussians.batch_adam`)."""
        t = self.cfg.train
        lrs = {"means": exponential_lr(t.lr_means, t.lr_means_final, step, t.iterations) * self.extent,
               "quats": t.lr_quats, "scales": t.lr_scales, "opacities": t.lr_opacities, "sh0": t.lr_sh0,
               "shN": t.lr_shN, "features": t.lr_features}
        return {k: v * self.lr_factor for k, v in lrs.items() if k in self.model.params}

    def model_lrs(self, step: int) -> list[float]:
        """Learning rate of each group of the networks' Adam at ``step`` (networks, T_sky,
        learned background, as present), decayed by ``TrainConfig.lr_model_decay`` over the run."""
        t = self.cfg.train
        decay = exponential_lr(1.0, t.lr_model_decay, step, t.iterations)
        return [lr * decay for lr in self.model_base_lrs]

    def view(self, i: int) -> dict:
        """View ``i`` on the device (:class:`~warpsky.train.photos.PhotoStore`, as
        :func:`warpsky.model.device_view`: ``image`` [H,W,3]; ``sky``, ``static``, ``transient``
        [H,W] float32 0/1 when masks are used; ``viewmat``, ``K``, ``width``, ``height``, ``name``)."""
        return self.photos.view(i)

    def posed_view(self, i: int) -> dict:
        """:meth:`view` with, for a training photo of a run that refines poses (``lr_pose``), its
        learnt correction as ``pose_delta`` [6] (:mod:`warpsky.camera_pose`; differentiable
        unless under no_grad); test photos and other runs: :meth:`view` as it is."""
        v = self.view(i)
        if self.poses is None or i not in self.pose_rows:
            return v
        return {**v, "pose_delta": self.poses.correction(self.pose_rows[i])}  # a new dict: the cached one stays bare

    # ------------------------------------------------------------------ the step

    def _jitter_generator(self, slot: int) -> torch.Generator:
        """The generator of the sky-ray jitter of slot ``slot`` of this step's batch. One photo a
        step: the trainer's ``generator`` (which also draws the split samples). More: one seeded
        by (seed, step, slot), so that a photo's rays do not depend on which process renders it
        and ``generator`` stays the same on every process."""
        t = self.cfg.train
        if t.batch_size == 1:
            return self.generator
        return torch.Generator(self.device).manual_seed(derived_seed(t.seed, self.step, slot))

    def _appearance_columns(self, width: int, slot: int) -> slice:
        """The columns of slot ``slot``'s photo (``width`` px) that this step reads its appearance
        from: all (also for plain 3DGS, which reads none), or with ``TrainConfig.appearance_crop``
        c < 1 a window of round(U[c, 1] width) columns at a uniform place, drawn on the host from a
        generator seeded by (seed, step, slot, width): no device sync, the same window on every
        process and after a resume."""
        t = self.cfg.train
        if t.appearance_crop >= 1 or self.model.networks is None:
            return slice(None)
        rng = random.Random(derived_seed(t.seed, self.step, slot, width))
        keep = max(1, round(width * rng.uniform(t.appearance_crop, 1.0)))
        start = rng.randrange(width - keep + 1)
        return slice(start, start + keep)

    def _upcoming(self, rest: list[int]) -> list[int]:
        """The views this process renders next: ``rest`` (this step's still to come), then its
        share of the next steps' draws."""
        b = self.cfg.train.batch_size
        ahead = self.draws.peek(PREFETCH * b)
        return rest + [i for k in range(0, len(ahead), b) for i in ahead[k: k + b][self.share]]

    def _supervised_psnr(self, image: torch.Tensor, v: dict) -> torch.Tensor:
        """PSNR [dB] (0-d, on the device) of the rendered ``image`` [H,W,3] against the photo of
        view ``v`` on the pixels the loss supervises: the non-transient ones when the loss uses
        the pseudo masks, else all."""
        keep = 1.0 - v["transient"] if "transient" in v and self.cfg.loss.pseudo_masks else None
        return psnr_tensor(image, v["image"], keep)

    def train_step(self, psnr: bool = True) -> dict[str, float]:
        """One optimisation step on ``batch_size`` training photos (this process renders its
        share). Returns the loss terms and, with ``psnr``, ``psnr`` [dB] on the supervised pixels
        (means over the batch), ``gaussians``, the strategy's counts and ``skipped`` (1 when the
        guard found a non-finite loss or gradient and no parameter moved). The PSNR feeds only
        the logs and the progress bar, so its ops (about 12 a photo) run only when asked for (the
        driver asks on its first step and the steps it logs); every process of a distributed run
        must ask alike. After repeated failures the guard restores the last good in-memory
        snapshot (row ``rolled_back``: 1, ``psnr`` NaN when asked for; ``self.step`` goes back
        with it); see warpsky.train.guard."""
        model, t = self.model, self.cfg.train
        batch = self.draws.take(t.batch_size)
        slots = self.slots
        infos, sums, names = [], None, None
        self._prepare_mlp_graph()
        for n, slot in enumerate(slots):
            v = self.posed_view(batch[slot])
            if n == 0:
                self.photos.prefetch(self._upcoming([batch[s] for s in slots[1:]]))
            # one sky lookup along the jittered rays for the sky colour match and the render, unless
            # there is no match or the render's rays are those of the corrected camera (pose refinement)
            share = model.has_sky and model.networks.config.sky_colour_match and "pose_delta" not in v
            generator = self._jitter_generator(slot)
            with model.networks.parts(self.graphs) if self.graphs else contextlib.nullcontext():
                app = model.view_appearance(v, columns=self._appearance_columns(v["width"], slot), jitter=share,
                                            generator=generator, keep_sky=share)
                behind = app.sky_seen[0] if app is not None and app.sky_seen is not None else None
                out = model.render(v, app, jitter=model.has_sky, generator=generator, behind=behind,
                                   absgrad=self.strategy.absgrad and self.strategy.collects(self.step))
            terms = sky_aware_loss(
                out["image"], v["image"], out["alpha"], v.get("transient"), v.get("sky"),
                app.l_s if app is not None else None, app.l_b if app is not None else None,
                model.networks.sky.implicit if model.has_sky else None, self.cfg.loss, sky_module=model.has_sky,
                sky_level=app.sky_level if app is not None else None, tv=app.sky_tv if app is not None else None,
            )
            info = out["meta"]
            info.update(width=v["width"], height=v["height"], n_cameras=t.batch_size)
            self.strategy.step_pre_backward(model.params, self.optimizers, self.strategy_state, self.step, info)
            with torch.autograd.set_multithreading_enabled(False):  # on this thread (module doc, step 4)
                terms["total"].backward(self.loss_seed)
            infos.append(info)
            measured = [x.detach() for x in terms.values()]
            if psnr:
                measured.append(self._supervised_psnr(out["image"], v))
            part = torch.stack(measured).double()
            sums, names = (part if sums is None else sums + part), [*terms, "psnr"] if psnr else [*terms]
        # the batch sums on every process; then the same gradients everywhere
        self.world.all_reduce_sum(sums)
        # the Gaussians' (new tensors at each refine), then the lasting ones: walking the
        # networks' modules a step cost about 0.4 ms of host time (H200 cProfile, 2026-12-25)
        named = [*model.params.items(), *self._lasting_named]
        self.world.all_reduce_grads([p for _, p in named])
        # the step's one read back: its loss terms and the guard's values together
        checked, probed = self.guard.probe(sums[names.index("total")], named)
        values = torch.cat([sums, *probed]).tolist()
        row = {name: value / t.batch_size for name, value in zip(names, values)}  # the batch means
        verdict = self.guard.judge(self.step, checked, values[len(names):], named)
        counts = {}
        if verdict.action == "ok":
            if verdict.snapshot:
                self._last_good = copy.deepcopy(self.state_dict())
            for name, lr in self.gaussian_lrs(self.step).items():
                self.optimizers[name].param_groups[0]["lr"] = lr
            if self.model_optimizer is not None:
                for group, lr in zip(self.model_optimizer.param_groups, self.model_lrs(self.step)):
                    group["lr"] = lr
            extra = [o for o in (self.model_optimizer, self.pose_optimizer) if o is not None]
            step_adams([*self.optimizers.values(), *extra])
            for _, p in named:  # every optimiser's parameters: zero_grad(set_to_none=True) each, in one loop
                p.grad = None
            reduce = self.world.all_reduce_sum if self.world.size > 1 else None  # one process: nothing to stack
            counts = self.strategy.step_post_backward(model.params, self.optimizers, self.strategy_state, self.step,
                                                      infos, generator=self.generator, all_reduce=reduce)
            if model.num_gaussians == 0:
                raise TrainingDiverged(f"step {self.step}: every Gaussian was pruned; check the scene's masks and "
                                       "the densification settings")
        elif verdict.action == "rollback" and self._last_good is not None:
            failed_at, guard_state = self.step, self.guard.state_dict()
            self.load_state_dict(self._last_good)
            self.guard.load_state_dict(guard_state)  # keep counting rollbacks across the restore
            # draw past the photos that led here, so the replay does not take the same path
            self.draws.take((failed_at - self.step + 1) * t.batch_size)
            failed = {"psnr": float("nan")} if psnr else {}  # the PSNR measured was of the state left behind
            return {**row, **failed, "gaussians": self.model.num_gaussians, "rolled_back": 1}
        self.step += 1
        row.update(gaussians=model.num_gaussians, skipped=int(verdict.action != "ok"), **counts)
        return row

    # ------------------------------------------------------------------ state

    def state_dict(self) -> dict:
        """Everything needed to continue exactly: step, the model (SplatModel.state_dict()),
        optimizer states, strategy state and RNG states (tensors on the device)."""
        return {
            "step": self.step,
            "train_seconds": self.train_seconds,
            "model": self.model.state_dict(),
            "optimizers": {k: o.state_dict() for k, o in self.optimizers.items()},
            "model_optimizer": self.model_optimizer.state_dict() if self.model_optimizer else None,
            "poses": ({"delta": self.poses.delta.detach().clone(), "optimizer": self.pose_optimizer.state_dict()}
                      if self.poses is not None else None),
            "strategy": self.strategy_state,
            "draws": self.draws.drawn,
            "rng": {"device": self.generator.get_state(), "torch": torch.get_rng_state()},
            "guard": self.guard.state_dict(),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` (from this configuration; tensors may come from the CPU).
        The near plane stays the one of this trainer's scene."""
        self.model.load_state_dict({**state["model"], "near_plane": None})
        self.step, self.train_seconds = int(state["step"]), float(state["train_seconds"])
        self.optimizers = make_optimizers(self.model.params, self.gaussian_lrs(self.step), self.cfg.train.batch_size)
        for k, o in self.optimizers.items():
            o.load_state_dict(state["optimizers"][k])
        if self.model_optimizer is not None:
            saved = state["model_optimizer"]
            groups = self.model_optimizer.state_dict()["param_groups"]
            if len(saved["param_groups"]) == len(groups) - 1:  # from before the learned background: fresh moments
                saved = {**saved, "param_groups": [*saved["param_groups"], groups[-1]]}
            self.model_optimizer.load_state_dict(saved)
        if self.poses is not None and state.get("poses") is not None:  # else (older runs): the scene's poses
            with torch.no_grad():
                self.poses.delta.copy_(state["poses"]["delta"])
            self.pose_optimizer.load_state_dict(state["poses"]["optimizer"])
        self.strategy_state = {k: v.to(self.device) if torch.is_tensor(v) else v for k, v in state["strategy"].items()}
        # checkpoints from before the epoch order kept a generator's state instead: they go on
        # with the epoch order from their number of draws
        self.draws.drawn = int(state.get("draws", self.step * self.cfg.train.batch_size))
        saved = state["rng"]["device"].cpu()
        if saved.numel() == self.generator.get_state().numel():
            self.generator.set_state(saved)
        else:  # saved on another kind of device (CPU and CUDA generators differ): exact resume is
            # impossible there anyway, so the ray-jitter stream restarts from the seed and step
            self.generator.manual_seed(self.cfg.train.seed + 1 + self.step)
        torch.set_rng_state(state["rng"]["torch"].cpu())
        self.guard.load_state_dict(state["guard"])
