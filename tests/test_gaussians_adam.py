"""step_adams: the trainer's optimizer step, the same values as Adam.step bit for bit."""

import torch

from warpsky.train.gaussians import make_optimizers, step_adams


def _twins(device):
    """Two identical sets of parameters with their optimizers: the trainer's kinds (one fused
    Adam a parameter, one with two groups, one whose second group's parameter gets no gradient)
    and one that step_adams hands to its own step (amsgrad)."""
    made = []
    for _ in range(2):
        g = torch.Generator().manual_seed(0)
        params = {k: torch.nn.Parameter(torch.randn(*shape, generator=g).to(device))
                  for k, shape in {"means": (50, 3), "opacities": (50,), "shN": (50, 15, 3)}.items()}
        net = [torch.nn.Parameter(torch.randn(8, 4, generator=g).to(device)) for _ in range(3)]
        opts = list(make_optimizers(params, {"means": 1e-3, "opacities": 5e-2, "shN": 2.5e-3}).values())
        opts.append(torch.optim.Adam([{"params": net[:2], "lr": 1e-3}, {"params": net[2:], "lr": 1e-4}],
                                     eps=1e-15, betas=(0.8, 0.99), fused=True))
        other = torch.nn.Parameter(torch.randn(6, generator=g).to(device))
        opts.append(torch.optim.Adam([other], lr=1e-2, amsgrad=True))
        made.append(([*params.values(), *net, other], opts))
    return made


def test_step_adams_equals_each_adam_step(device):
    (pa, oa), (pb, ob) = _twins(device)
    g = torch.Generator().manual_seed(1)
    for step in range(5):
        grads = [torch.randn(p.shape, generator=g).to(device) * 10.0 ** (step - 2) for p in pa]
        for params in (pa, pb):
            for i, (p, grad) in enumerate(zip(params, grads)):
                p.grad = None if (i == 5 and step % 2) else grad.clone()  # the second group's now and then
        for o in oa:
            o.param_groups[0]["lr"] *= 0.9
            o.step()
        for o in ob:
            o.param_groups[0]["lr"] *= 0.9
        step_adams(ob)
    for a, b in zip(pa, pb):
        assert torch.equal(a, b)
    for x, y in zip(oa, ob):
        for p, q in zip([p for g_ in x.param_groups for p in g_["params"]], [q for g_ in y.param_groups for q in g_["params"]]):
            assert x.state[p].keys() == y.state[q].keys()
            for k in x.state[p]:
                assert torch.equal(x.state[p][k], y.state[q][k]), k
                assert x.state[p][k].device == y.state[q][k].device and x.state[p][k].dtype == y.state[q][k].dtype, k
    assert float(ob[0].state[pb[0]]["step"]) == 5
    assert float(ob[3].state[pb[5]]["step"]) == 3  # stepped only where it had a gradient (steps 0, 2, 4)
