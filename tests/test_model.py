"""The model (docs/method.md 8): stability loss, encoder ops, gradients, and that it learns."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch import nn

from forcelabel.config import default_settings
from forcelabel.learning.model.cvae import ForceCVAE, ModelSpec
from forcelabel.learning.model.encoder import (
    PointBatchNorm1d,
    PointBatchNorm2d,
    PointConv1d,
    PointConv2d,
    ball_group,
    farthest_point_sample,
    gather,
    three_nn,
)
from forcelabel.learning.model.losses import kl_weight, part_force_loss, stability_loss, tangent_basis, total_loss
from forcelabel.learning.points import class_values, force_bin_edges

torch.set_num_threads(1)

G = torch.tensor([[0.0, 0.0, -9.81]], dtype=torch.float64)


def _pinch(forces):
    """A 6 cm wide box held by two opposing contacts on its sides (and an idle top point)."""
    p = torch.tensor([[[0.03, 0.0, 0.0], [-0.03, 0.0, 0.0], [0.0, 0.0, 0.05]]], dtype=torch.float64)
    n = torch.tensor([[[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]], dtype=torch.float64)
    return p, n, torch.tensor([forces], dtype=torch.float64)


def test_stability_zero_for_balanced_forces_within_the_cone():
    # 6 N each side: friction up to 6 N each (mu = 1) holds 9.81 N
    p, n, f = _pinch([6.0, 6.0, 0.0])
    assert stability_loss(p, n, f, G, mass=1.0, mu=1.0).item() < 1e-6
    # a tripod from below, off the centre line: normal forces alone balance gravity
    ang = torch.tensor([0.0, 2.1, 4.2], dtype=torch.float64)
    pts = torch.stack([0.04 * ang.cos(), 0.04 * ang.sin(), torch.full_like(ang, -0.05)], -1)[None]
    nrm = torch.tensor([[0.0, 0.0, -1.0]], dtype=torch.float64).expand(3, 3)[None]
    # weights that put the centre of pressure under the centre of mass
    a = torch.stack([pts[0, :, 0], pts[0, :, 1], torch.ones(3, dtype=torch.float64)])
    w = torch.linalg.solve(a, torch.tensor([0.0, 0.0, 9.81], dtype=torch.float64))
    assert (w > 0).all()
    assert stability_loss(pts, nrm, w[None], G).item() < 1e-6


def test_stability_grows_when_a_force_is_removed():
    p, n, f = _pinch([6.0, 6.0, 0.0])
    balanced = stability_loss(p, n, f, G).item()
    _, _, one = _pinch([6.0, 0.0, 0.0])
    removed = stability_loss(p, n, one, G).item()
    assert removed > balanced + 0.1
    # no force at all: the full weight, 1 by the normalisation
    _, _, none = _pinch([0.0, 0.0, 0.0])
    assert stability_loss(p, n, none, G).item() == pytest.approx(1.0)
    # too little grip: friction capped at mu F_i cannot hold the weight
    _, _, weak = _pinch([4.0, 4.0, 0.0])
    expected = ((9.81 - 8.0) / 9.81) ** 2
    assert stability_loss(p, n, weak, G).item() == pytest.approx(expected, rel=1e-3)
    # friction scales with mu
    assert stability_loss(p, n, f, G, mu=0.5).item() > 1e-3


def _supports(points, normals, forces, idle=()):
    """Contact points (B = 1) below an object, outward normals, normal forces (N), and
    idle points (no force) that only set the object's size l = sqrt(mean |p|^2)."""
    p = [*points, *idle]
    n = [*normals, *([[0.0, 0.0, 1.0]] * len(idle))]
    f = [*forces, *([0.0] * len(idle))]
    as_t = lambda x: torch.tensor([x], dtype=torch.float64)  # noqa: E731
    return as_t(p), as_t(n), as_t(f)


def _size(p):
    return float(p[0].pow(2).sum(-1).mean().sqrt())


@pytest.mark.parametrize("cone", ["box", "disk"])
def test_stability_loss_closed_forms_of_the_hand_made_cases(cone):
    """L = |R_F|^2 / (m g)^2 + |R_tau|^2 / (m g l)^2, minimised over the friction
    (docs/method.md 8's cases): no force 1; one support under the centre of mass carrying
    m g 0, and m g / 2 1/4; two supports off the centre of mass sharing m g 0; one
    support carrying m g at a horizontal offset a, a depth h below the centre of mass
    a^2 / (l^2 + h^2) (friction trades torque for net force); what w_stability = 2 then
    weighs."""
    mg, down = 9.81, [0.0, 0.0, -1.0]
    idle = [[0.05, 0.05, 0.05], [-0.05, -0.05, 0.05]]

    def loss(points, normals, forces):
        p, n, f = _supports(points, normals, forces, idle)
        return stability_loss(p, n, f, G, cone=cone).item(), _size(p)

    assert loss([[0.0, 0.0, -0.04]], [down], [0.0])[0] == pytest.approx(1.0)
    assert loss([[0.0, 0.0, -0.04]], [down], [mg])[0] == pytest.approx(0.0, abs=1e-12)
    assert loss([[0.0, 0.0, -0.04]], [down], [mg / 2])[0] == pytest.approx(0.25, rel=1e-9)
    assert loss([[0.03, 0.0, -0.04], [-0.03, 0.0, -0.04]], [down, down], [mg / 2, mg / 2])[0] == pytest.approx(
        0.0, abs=1e-12)
    a, h = 0.02, 0.04
    value, size = loss([[a, 0.0, -h]], [down], [mg])
    assert value == pytest.approx(a**2 / (size**2 + h**2), rel=1e-6)


def test_stability_loss_box_cone_is_the_appendix_s():
    """A pinch whose friction must lie on a diagonal of each point's tangent basis
    (b, t): the box cone (gamma, delta in [-1, 1], the appendix's) holds the weight
    with mu F sqrt(2) per point; the disk cone only mu F: L = (1 - 1 / sqrt(2))^2."""
    from forcelabel.learning.model.losses import tangent_basis

    n = torch.tensor([[[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]], dtype=torch.float64)
    p = 0.03 * n
    b, t = tangent_basis(n)
    # gravity along the first point's b + t diagonal: that point needs friction along it
    g_dir = -(b[0, 0] + t[0, 0]) / np.sqrt(2.0)
    for k in range(2):  # the second point's basis puts the same direction on its diagonal
        comp = torch.stack([(g_dir * b[0, k]).sum(), (g_dir * t[0, k]).sum()])
        assert torch.allclose(comp.abs(), torch.full((2,), 2 ** -0.5, dtype=torch.float64))
    gravity = (9.81 * g_dir)[None]
    f = torch.full((1, 2), 9.81 / 2 / np.sqrt(2.0), dtype=torch.float64)  # mu F = m g / (2 sqrt 2)
    assert stability_loss(p, n, f, gravity, cone="box").item() == pytest.approx(0.0, abs=1e-10)
    assert stability_loss(p, n, f, gravity, cone="disk").item() == pytest.approx((1 - 2 ** -0.5) ** 2, rel=1e-6)


def test_stability_gradient_pushes_towards_balance():
    p, n, f = _pinch([4.0, 4.0, 0.0])
    f = f.clone().requires_grad_(True)
    stability_loss(p, n, f, G).sum().backward()
    assert f.grad[0, 0] < 0 and f.grad[0, 1] < 0  # more grip helps


def test_part_force_loss_compares_each_parts_summed_force():
    # sample 0: part 3 has two contact points (0.5 + 1.5 N = 2 N), part 15 one (3 N);
    # the point of part 7 is not in contact and does not count
    part = torch.tensor([[3, 3, 15, 7], [0, 0, 0, 0]])
    true = torch.tensor([[0.5, 1.5, 3.0, 9.0], [0.0, 0.0, 0.0, 0.0]])
    in_contact = torch.tensor([[True, True, True, False], [False, False, False, False]])
    weight_n = torch.tensor([9.81, 9.81])
    # the same part totals, spread otherwise over the part's points: no loss
    same = torch.tensor([[1.0, 1.0, 3.0, 0.0], [5.0, 5.0, 5.0, 5.0]])
    assert part_force_loss(same, true, part, in_contact, weight_n).abs().max().item() < 1e-7
    # part 3 gets 1 N too much, part 15 2 N too little: (1 + 2) / 2 parts / 9.81 N
    off = torch.tensor([[1.5, 1.5, 1.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
    loss = part_force_loss(off, true, part, in_contact, weight_n)
    assert loss[0].item() == pytest.approx(1.5 / 9.81, rel=1e-6)
    assert loss[1].item() == 0.0  # no contact point


def test_tangent_basis_is_orthonormal():
    n = torch.nn.functional.normalize(torch.randn(1, 50, 3), dim=-1)
    b, t = tangent_basis(n)
    for u, v in ((n, b), (n, t), (b, t)):
        assert torch.allclose((u * v).sum(-1), torch.zeros(1, 50), atol=1e-5)
    assert torch.allclose(b.norm(dim=-1), torch.ones(1, 50), atol=1e-5)


def test_encoder_ops():
    torch.manual_seed(0)
    x = torch.randn(2, 200, 3)
    idx = farthest_point_sample(x, 20)
    assert idx.shape == (2, 20)
    assert all(len(set(row.tolist())) == 20 for row in idx)
    assert torch.all(idx[:, 0] == 0)
    centres = gather(x, idx)
    groups = ball_group(x, centres, 0.8, 8)
    d = (gather(x, groups) - centres.unsqueeze(2)).norm(dim=-1)
    assert torch.all(d <= 0.8 + 1e-6)
    # rotation does not change the neighbourhoods
    q, _ = torch.linalg.qr(torch.randn(3, 3))
    xr = x @ q.T
    assert torch.equal(farthest_point_sample(xr, 20), idx)
    nn_idx, w = three_nn(x, centres)
    assert torch.allclose(w.sum(-1), torch.ones(2, 200))


@pytest.mark.parametrize("dims", [1, 2])
def test_channel_last_layers_are_the_convolution_and_batch_norm_they_extend(dims):
    """The encoder's per-point layers on channel-last input give what a 1x1 convolution
    and a batch norm give on the same data channel-first: outputs, gradients, running
    statistics and state dict."""
    conv_cls, norm_cls = (nn.Conv1d, nn.BatchNorm1d) if dims == 1 else (nn.Conv2d, nn.BatchNorm2d)
    ours_cls = (PointConv1d, PointBatchNorm1d) if dims == 1 else (PointConv2d, PointBatchNorm2d)
    torch.manual_seed(0)
    ref = nn.Sequential(conv_cls(5, 7, 1), norm_cls(7))
    ours = nn.Sequential(ours_cls[0](5, 7, 1), ours_cls[1](7))
    ours.load_state_dict(ref.state_dict())
    shape = (3, 40, 5) if dims == 1 else (3, 10, 4, 5)  # channel-last
    x = torch.randn(*shape, requires_grad=True)
    x_first = x.detach().movedim(-1, 1).clone().requires_grad_(True)  # (3, 5, ...)
    y, y_ref = ours(x), ref(x_first).movedim(1, -1)
    assert torch.allclose(y, y_ref, atol=1e-5)
    (y * torch.arange(7.0)).sum().backward()
    (y_ref * torch.arange(7.0)).sum().backward()
    assert torch.allclose(x.grad, x_first.grad.movedim(1, -1), atol=1e-5)
    assert torch.allclose(ours[0].weight.grad, ref[0].weight.grad, atol=1e-4)
    assert torch.allclose(ours[1].running_var, ref[1].running_var)
    assert ours.state_dict().keys() == ref.state_dict().keys()
    ours.eval(), ref.eval()
    assert torch.allclose(ours(x), ref(x_first).movedim(1, -1), atol=1e-5)


def test_kl_annealing_is_linear_and_capped():
    assert kl_weight(0, 100, 1e-7, 0.05) == pytest.approx(1e-7)
    assert kl_weight(50, 100, 1e-7, 0.05) == pytest.approx(0.025, rel=1e-3)
    assert kl_weight(200, 100, 1e-7, 0.05) == pytest.approx(0.05)


# ---------------------------------------------------------------------------- model


def tiny_spec(n_classes=16):
    return ModelSpec(hidden=8, latent=4, neurons=16, sa_points=[32, 8], sa_radius_m=[0.03, 0.06],
                     sa_neighbours=[8, 8], n_force_classes=n_classes)


def synthetic_batch(b=4, n=128, seed=0):
    """Points on spheres, contact on a cap at +x and -x, parts by quadrant, forces on the cap."""
    g = torch.Generator().manual_seed(seed)
    dirs = torch.nn.functional.normalize(torch.randn(b, n, 3, generator=g), dim=-1)
    xyz = 0.04 * dirs
    contact = (dirs[..., 0].abs() > 0.7).float()
    part = ((dirs[..., 1] > 0).long() * 8 + (dirs[..., 2] > 0).long() * 4 + (dirs[..., 0] > 0).long() * 2
            + (dirs[..., 1].abs() > 0.5).long()) % 16
    edges = force_bin_edges(0.002, 5.0, 16)
    force = contact * (0.05 + 0.2 * dirs[..., 2].abs())
    from forcelabel.learning.points import force_class

    cls = torch.from_numpy(force_class(force.numpy(), edges))
    return {
        "xyz": xyz, "normals": dirs, "gravity": torch.tensor([[0.0, 0.0, -9.81]]).expand(b, 3),
        "contact": contact, "part": part, "force": force, "force_class": cls,
        "weight": torch.ones(b),
    }, class_values(edges)


@pytest.fixture
def settings():
    """The default settings (docs/method.md's values)."""
    return default_settings()


def _loss(model, batch, settings, w_kl):
    out = model(batch["xyz"], batch["normals"], batch["gravity"], batch["contact"], batch["part"], batch["force_class"])
    return total_loss(out, batch, settings.train, w_kl, 1.0, 0.5)


def test_gradients_reach_every_parameter(settings):
    torch.manual_seed(0)
    batch, values = synthetic_batch()
    model = ForceCVAE(tiny_spec(), torch.tensor(values))
    loss, _ = _loss(model, batch, settings, 0.05)
    loss.backward()
    missing = [name for name, p in model.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    assert not missing
    zero = [name for name, p in model.named_parameters() if p.grad.abs().sum() == 0]
    assert not zero, f"no gradient reaches {zero}"


def test_fifty_steps_halve_the_loss_on_a_fixed_batch(settings):
    torch.manual_seed(0)
    batch, values = synthetic_batch(b=4, n=128)
    model = ForceCVAE(tiny_spec(), torch.tensor(values))
    opt = torch.optim.Adam(model.parameters(), lr=settings.train.learning_rate)
    losses = []
    for step in range(50):
        loss, _ = _loss(model, batch, settings, kl_weight(step, 50, 1e-7, 0.05))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert np.mean(losses[-5:]) <= 0.5 * losses[0], losses


def test_sampling_shapes_and_conditioning():
    torch.manual_seed(0)
    batch, values = synthetic_batch(b=2)
    model = ForceCVAE(tiny_spec(), torch.tensor(values)).eval()
    args = (batch["xyz"], batch["normals"], batch["gravity"])
    gen = torch.Generator().manual_seed(1)
    out = model.sample(*args, generator=gen)
    assert out["contact"].shape == (2, 128) and out["part"].shape == (2, 128)
    assert out["force_logits"].shape == (2, 128, 16)
    assert torch.all((out["contact"] >= 0) & (out["contact"] <= 1))
    assert torch.all(out["force"] >= 0)
    given = model.sample(*args, generator=gen, contact=batch["contact"], part=batch["part"])
    assert torch.equal(given["contact"], batch["contact"]) and torch.equal(given["part"], batch["part"])
    z0a = model.sample(*args, zero=True)
    z0b = model.sample(*args, zero=True)
    assert torch.equal(z0a["force"], z0b["force"])


def test_a_kl_below_its_floor_counts_as_the_floor_and_pulls_no_further(settings):
    """train.kl_floor_nats (free bits): a posterior KL under the floor is logged and
    weighed as the floor (robust: sqrt(1 + 25) - 1 for 5 nats), and no gradient of the
    KL term reaches the encoder's log-std; with the floor off the KL is its own value."""
    torch.manual_seed(0)
    batch, values = synthetic_batch()
    model = ForceCVAE(tiny_spec(), torch.tensor(values))
    out = model(batch["xyz"], batch["normals"], batch["gravity"], batch["contact"], batch["part"], batch["force_class"])
    plain = total_loss(out, batch, settings.train, 1.0, 1.0, 0.5)[1]
    assert plain["kl_contact"] < 5.0
    floored = settings.updated({"train": {"kl_floor_nats": 5.0}}).train
    loss_kl, terms = total_loss(out, batch, floored, 1.0, 1.0, 0.5)
    assert terms["kl_contact"] == pytest.approx(math.sqrt(26.0) - 1.0)
    assert terms["kl_part"] == pytest.approx(math.sqrt(26.0) - 1.0)
    loss_none, _ = total_loss(out, batch, floored, 0.0, 1.0, 0.5)  # the same loss without the KL term
    grad = torch.autograd.grad(loss_kl - loss_none, out["logstd_contact"], retain_graph=True)[0]
    assert torch.count_nonzero(grad) == 0
