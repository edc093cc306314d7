r"""The training losses: reconstruction, part, force, KL (annealed) and stability.

With per-sample weight w_b (the samples table's, lower for unstable samples) and the
per-point weight a_i = 1 + contact_weight * C_i (ContactGen's, so the few contact
points count), means taken over the batch's samples b and points i:

    L = w_rec (L_contact + w_part L_part + w_force (L_force + w_part_force L_T))
        + w_KL(t) (KL_c + KL_h + KL_f) + w_stability L_stab

    L_contact = mean_b w_b mean_i a_i |C_i - C^_i|          (ContactGen's L1)
    L_part    = mean_b w_b mean_i a_i CE(h_i, part logits_i)
    L_force   = mean_b w_b mean_i a_i CE(class_i, force logits_i)
    L_T       = mean_b w_b mean_{k in K_b} |T^_bk - T_bk| / (m |g|)
    L_stab    = mean_b w_b L_stability_b
    KL_*      = robust(max(mean_b KL(q(z | .) || N(0, I)), kl_floor)),  robust(k) = sqrt(1 + k^2) - 1
    w_KL(t)   = clip(kl_min + (kl_max - kl_min) t / T, kl_min, kl_max)

L_T is the part-force term: K_b the hand parts of sample b's contact points
(C_i > C_th), T_bk = sum_{i: h_i = k, C_i > C_th} F_i the force on part k (N, the
labels' normal forces on it) and T^_bk the same sum of the expected forces F^_i,
divided by the object's weight m |g| to be dimensionless. The class cross-entropy
L_force fits each point's force alone; a part's force is the sum over its region,
whose size the decoder must count, and an L1 loss on it drives the model towards
the median part force of a shape, the best guess under the evaluation's error.

t the optimiser step, T all steps of the run (ContactGen's linear annealing and
robust KL); kl_floor (``train.kl_floor_nats``, 0: off) the "free bits" below which a
latent's KL is not pushed down, so that the latent is not driven to carry nothing.
The stability loss is :func:`stability_loss` of the expected forces
F_i = sum_k p_ik v_k at the points in contact (C_i > C_th; zero elsewhere), weighted
by the sample's weight like the reconstruction: a sample whose object fell has
contact points that cannot hold it, and more force there teaches nothing.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F

from forcelabel.config import TrainSettings


def kl_weight(step: int, total_steps: int, kl_min: float, kl_max: float) -> float:
    """ContactGen's KL weight: linear from kl_min at step 0 to kl_max at the last step."""
    w = kl_min + (kl_max - kl_min) * step / max(1, total_steps)
    return float(min(max(w, kl_min), kl_max))


def kl_normal(mean: torch.Tensor, logstd: torch.Tensor) -> torch.Tensor:
    """KL(N(mean, exp(logstd)^2) || N(0, I)), summed over the latent, per sample (B,)."""
    return (0.5 * (mean**2 + torch.exp(2 * logstd) - 1.0) - logstd).sum(-1)


def robust(kl: torch.Tensor) -> torch.Tensor:
    return torch.sqrt(1.0 + kl**2) - 1.0


def tangent_basis(normals: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Two unit tangents (b, t) of each normal, so that (n, b, t) is orthonormal."""
    n = normals / normals.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    # the coordinate axis least aligned with n, crossed with n
    axis = torch.zeros_like(n)
    axis.scatter_(-1, n.abs().argmin(-1, keepdim=True), 1.0)
    b = torch.cross(n, axis, dim=-1)
    b = b / b.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return b, torch.cross(n, b, dim=-1)


CONE_BOX = "box"
CONE_DISK = "disk"


def _project_cone(u: torch.Tensor, cone: str = CONE_BOX) -> torch.Tensor:
    """Each pair (gamma_i, delta_i) of u (B, N, 2) onto the box [-1, 1]^2 (the
    appendix's) or the unit disk."""
    if cone == CONE_BOX:
        return u.clamp(-1.0, 1.0)
    if cone == CONE_DISK:
        return u / u.norm(dim=-1, keepdim=True).clamp_min(1.0)
    raise ValueError(f"friction cone {cone!r} is not 'box' or 'disk'")


def wrench_system(points, normals, force, gravity, mass, mu):
    """The residual r(u) = A u + b of :func:`stability_loss`, as (A (B, 6, 2N), b (B, 6))."""
    g_norm = gravity.norm(dim=-1).clamp_min(1e-12)  # (B,)
    weight = mass * g_norm  # m |g|, N
    length = points.norm(dim=-1).pow(2).mean(-1).sqrt().clamp_min(1e-6)  # l, m
    tb, tt = tangent_basis(normals)
    n = normals / normals.norm(dim=-1, keepdim=True).clamp_min(1e-12)

    def wrench(direction):  # unit force along direction at each point -> (B, N, 6)
        torque = torch.cross(points, direction, dim=-1) / length[:, None, None]
        return torch.cat([direction, torque], -1)

    scale = (force / weight[:, None]).unsqueeze(-1)  # F_i / (m |g|)
    b = (scale * wrench(-n)).sum(1)
    b = b + torch.cat([mass * gravity / weight[:, None], torch.zeros_like(gravity)], -1)
    cols = torch.stack([scale * mu * wrench(tb), scale * mu * wrench(tt)], 2)  # (B, N, 2, 6)
    a = cols.reshape(cols.shape[0], -1, 6).transpose(1, 2)  # (B, 6, 2N)
    return a, b


@torch.no_grad()
def solve_friction(a: torch.Tensor, b: torch.Tensor, iterations: int = 50, cone: str = CONE_BOX) -> torch.Tensor:
    """argmin_u |A u + b|^2 with every (gamma_i, delta_i) in the cone (box or disk).

    Starts at the minimum-norm unconstrained solution, projected, then runs FISTA
    (projected accelerated gradient, step 1 / lambda_max(A A^T)). Float64 inside.
    """
    dtype = a.dtype
    a, b = a.double(), b.double()
    bsz, _, m = a.shape
    aat = a @ a.transpose(1, 2)  # (B, 6, 6)
    eps = 1e-12 * aat.diagonal(dim1=1, dim2=2).sum(-1).clamp_min(1e-30)
    eye = torch.eye(6, dtype=a.dtype, device=a.device)
    y = torch.linalg.solve(aat + eps[:, None, None] * eye, -b.unsqueeze(-1))
    u = (a.transpose(1, 2) @ y).squeeze(-1)
    u = _project_cone(u.reshape(bsz, -1, 2), cone).reshape(bsz, m)
    lam = torch.linalg.eigvalsh(aat)[:, -1].clamp_min(1e-30)
    step = (1.0 / lam)[:, None]
    x, z, t = u, u, 1.0
    for _ in range(iterations):
        grad = (a.transpose(1, 2) @ ((a @ z.unsqueeze(-1)).squeeze(-1) + b).unsqueeze(-1)).squeeze(-1)
        x_new = _project_cone((z - step * grad).reshape(bsz, -1, 2), cone).reshape(bsz, m)
        t_new = 0.5 * (1.0 + (1.0 + 4.0 * t * t) ** 0.5)
        z = x_new + ((t - 1.0) / t_new) * (x_new - x)
        x, t = x_new, t_new
    # keep the better of the start and the iterate (FISTA is not monotone)
    def res(v):
        return ((a @ v.unsqueeze(-1)).squeeze(-1) + b).pow(2).sum(-1)

    better = res(x) <= res(u)
    return torch.where(better[:, None], x, u).to(dtype)


def stability_loss(
    points: torch.Tensor,
    normals: torch.Tensor,
    force: torch.Tensor,
    gravity: torch.Tensor,
    mass: float = 1.0,
    mu: float = 1.0,
    iterations: int = 50,
    cone: str = CONE_BOX,
) -> torch.Tensor:
    r"""Net force and torque on the object of per-point forces plus gravity, per sample.

    Points p_i (B, N, 3) in metres relative to the object's centre of mass, outward
    normals n_i, normal forces F_i >= 0 (B, N) in N (pushing along -n_i, into the
    object), gravity g (B, 3) in m/s^2 acting on mass m at the centre of mass. Each
    point may add friction in its tangent plane (b_i, t_i, :func:`tangent_basis`):

        f_i   = F_i (-n_i + mu (gamma_i b_i + delta_i t_i))
        R_F   = sum_i f_i + m g
        R_tau = sum_i p_i x f_i
        L     = min over (gamma, delta) of |R_F|^2 / (m |g|)^2 + |R_tau|^2 / (m |g| l)^2

    with (gamma_i, delta_i) in the box [-1, 1]^2 (``cone`` "box", the appendix's
    F_f = mu gamma b + mu delta t, read relative to the normal force as Coulomb's
    law has it) or the unit disk ("disk", the isotropic cone), and l = sqrt(mean_i
    |p_i|^2) the object's size, so that L is dimensionless: L = 1 for no force at
    all, 0 for any force set that can hold the object still with friction inside
    the cone (the friction is the best one for the forces, as in a static
    equilibrium). Closed forms: one support under the centre of mass
    carrying m g gives 0, carrying m g / 2 gives 1/4; one support carrying m g at a
    horizontal offset a, a depth h below the centre of mass gives a^2 / (l^2 + h^2)
    (friction trades torque for net force). The inner minimum is solved without
    gradient (:func:`solve_friction`); by Danskin's theorem the gradient of L in F
    is then that of the residual at the minimiser. Returns L per sample, (B,).
    """
    a, b = wrench_system(points, normals, force, gravity, mass, mu)
    u = solve_friction(a.detach(), b.detach(), iterations, cone)
    r = (a @ u.unsqueeze(-1)).squeeze(-1) + b
    return r.pow(2).sum(-1)


def map_losses(out: dict, batch: dict, contact_weight: float) -> dict[str, torch.Tensor]:
    """L_contact, L_part, L_force of a batch (see the module docstring)."""
    c = batch["contact"]
    a = 1.0 + contact_weight * c
    w = batch["weight"]

    def per_sample(x):  # (B, N) -> weighted mean over the batch
        return (w * (a * x).mean(-1)).mean()

    l_contact = per_sample((c - out["contact"]).abs())
    l_part = per_sample(F.cross_entropy(out["part_logits"].transpose(1, 2), batch["part"], reduction="none"))
    l_force = per_sample(F.cross_entropy(out["force_logits"].transpose(1, 2), batch["force_class"], reduction="none"))
    return {"contact": l_contact, "part": l_part, "force": l_force}


def part_force_loss(
    force: torch.Tensor, true_force: torch.Tensor, part: torch.Tensor, in_contact: torch.Tensor,
    weight_n: torch.Tensor, n_parts: int = 16,
) -> torch.Tensor:
    """L_T per sample (B,): mean over the parts in contact of |T^_k - T_k| / (m |g|).

    ``force`` and ``true_force`` (B, N) N, ``part`` (B, N) part ids, ``in_contact``
    (B, N) bool, ``weight_n`` (B,) the object's weight m |g| (N). A sample without
    contact points gives 0.
    """
    member = F.one_hot(part, n_parts).to(force.dtype) * in_contact.unsqueeze(-1).to(force.dtype)
    t_hat = (member * force.unsqueeze(-1)).sum(1)  # (B, P)
    t_true = (member * true_force.unsqueeze(-1)).sum(1)
    present = (member.sum(1) > 0).to(force.dtype)
    err = ((t_hat - t_true).abs() * present).sum(-1) / present.sum(-1).clamp_min(1.0)
    return err / weight_n


def total_loss(
    out: dict, batch: dict, train: TrainSettings, w_kl: float, mass: float, contact_threshold: float = 0.5
) -> tuple[torch.Tensor, dict[str, float]]:
    """The loss of a batch and its terms (floats), with the training settings ``train``
    (its weights, KL form and friction); ``mass`` the object's (kg).

    The stability loss sees the expected forces of the points in contact
    (C_i > contact_threshold, the map the force decoder was given): the forces the
    grasp applies. Unmasked, the small probabilities of the higher classes at the
    thousands of points away from the hand would add up to a haze of force all
    around the object that holds it trivially.
    """
    terms = map_losses(out, batch, train.contact_weight)
    kls = {}
    for name in ("contact", "part", "force"):
        kl = kl_normal(out[f"mean_{name}"], out[f"logstd_{name}"]).mean()
        if train.kl_floor_nats:
            kl = kl.clamp_min(float(train.kl_floor_nats))  # free bits: no pull below the floor
        kls[name] = robust(kl) if train.robust_kl else kl
    in_contact = batch["contact"] > contact_threshold
    force = out["force"] * in_contact.to(out["force"].dtype)
    stab = (batch["weight"] * stability_loss(
        batch["xyz"], batch["normals"], force, batch["gravity"], mass, train.friction_mu, train.stability_iterations,
        train.friction_cone,
    )).mean()
    weight_n = mass * batch["gravity"].norm(dim=-1).clamp_min(1e-12)
    part_force = (batch["weight"] * part_force_loss(
        force, batch["force"].to(force.dtype), batch["part"], in_contact, weight_n, out["part_logits"].shape[-1]
    )).mean()
    rec = (terms["contact"] + train.w_part * terms["part"]
           + train.w_force * (terms["force"] + train.w_part_force * part_force))
    kl_sum = kls["contact"] + kls["part"] + kls["force"]
    loss = train.w_rec * rec + w_kl * kl_sum + train.w_stability * stab
    log = {
        "loss": float(loss.detach()),
        "contact": float(terms["contact"].detach()),
        "part": float(terms["part"].detach()),
        "force": float(terms["force"].detach()),
        "part_force": float(part_force.detach()),
        "kl_contact": float(kls["contact"].detach()),
        "kl_part": float(kls["part"].detach()),
        "kl_force": float(kls["force"].detach()),
        "stability": float(stab.detach()),
        "w_kl": w_kl,
    }
    return loss, log
