"""ContactGen's cascade of cVAEs with a force branch (docs/method.md 8).

An object's points x_i (metres, centred on its centre of mass, in a frame whose
gravity is the input ``gravity``) with normals n_i give per-point features
c_i = PointNet2(x_i, [n_i, g / |g|]) (:mod:`.encoder`). Three cVAEs follow, each a
PointNet encoder to a Gaussian posterior q(z | ...) and a PointNet decoder from
z ~ N(0, I) at sampling:

- contact: q(z_c | c, C) -> C_i = sigmoid(D_c(c_i, z_c));
- part:    q(z_h | c, z_c, e(h)) -> part logits D_h(c_i, z_h, z_c, C_i) (16 parts);
- force:   q(z_f | c, C, e(h), v_F) -> force-class logits D_f(c_i, z_f, e(h_i), C_i, m)
  (s classes; ContactGen's direction map is replaced by this branch).

e(h) is a learned embedding of the part. Two inputs go beyond ContactGen's decoders,
which see each point alone: the part decoder sees the point's contact value C_i,
and the force decoder a context m of the whole contact and part maps, the mean over
the points of a shared MLP u_i = U(c_i, C_i, e(h_i)), and the context of the
point's own part region, r_i = sum_{j: h_j = h_i} C_j u_j / sum_{j: h_j = h_i} C_j,
with the region's size log(1 + sum_{j: h_j = h_i} C_j). A label's force is shared
over the points of its contact region (F_i = N_j / |A_j|), so a point's force
depends on how many points of its part are in contact and where: a per-point
decoder cannot count them. In training the part and force decoders see
the true maps (teacher forcing, as ContactGen's direction decoder sees the true
parts); at sampling each stage feeds the next with its own prediction (the argmax
part, the sampled contact map). The expected force F_i = sum_k p_ik v_k over the
class probabilities, with v_k a representative force of class k
(:func:`forcelabel.learning.points.class_values`), is what the stability loss sees.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
from torch import nn
from torch.nn import functional as F

from forcelabel.learning.model.encoder import PointBatchNorm1d, PointConv1d, PointNet2Encoder
from forcelabel.learning.model.losses import kl_normal


class PointMLP(nn.Module):
    """ContactGen's PointNet: a shared per-point MLP (h, 2h, 4h, out), max-pooled too."""

    def __init__(self, c_in: int, hidden: int, out_dim: int):
        super().__init__()
        h = hidden
        self.net = nn.Sequential(
            PointConv1d(c_in, h, 1), PointBatchNorm1d(h), nn.ReLU(inplace=True),
            PointConv1d(h, 2 * h, 1), PointBatchNorm1d(2 * h), nn.ReLU(inplace=True),
            PointConv1d(2 * h, 4 * h, 1), PointBatchNorm1d(4 * h), nn.ReLU(inplace=True),
            PointConv1d(4 * h, out_dim, 1),
        )

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, N, c_in) -> per-point (B, N, out), pooled (B, out)."""
        y = self.net(x)
        return y, y.max(dim=1).values


class LatentHead(nn.Module):
    """A residual fully connected block to the mean and log-std of a Gaussian."""

    def __init__(self, c_in: int, neurons: int, latent: int):
        super().__init__()
        self.fc0 = nn.Linear(c_in, neurons)
        self.fc1 = nn.Linear(neurons, neurons)
        self.skip = nn.Linear(c_in, neurons, bias=False)
        self.mean = nn.Linear(neurons, latent)
        self.logstd = nn.Linear(neurons, latent)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.skip(x) + self.fc1(F.relu(self.fc0(F.relu(x))))
        h = F.leaky_relu(h, 0.2)
        return self.mean(h), self.logstd(h).clamp(-10.0, 5.0)


@dataclass
class ModelSpec:
    """The model's hyperparameters (saved with the checkpoint)."""

    n_parts: int = 16
    n_force_classes: int = 16
    hidden: int = 32
    latent: int = 16
    neurons: int = 128
    sa_points: list[int] = field(default_factory=lambda: [512, 128])
    sa_radius_m: list[float] = field(default_factory=lambda: [0.02, 0.04])
    sa_neighbours: list[int] = field(default_factory=lambda: [32, 32])
    #: coordinates are divided by this (m) before the encoder
    coord_scale_m: float = 0.1

    def to_dict(self) -> dict:
        return asdict(self)


class ForceCVAE(nn.Module):
    """The cascade contact -> part -> force (see the module docstring).

    ``class_values`` (s,) are the representative forces (N) of the force classes.
    """

    def __init__(self, spec: ModelSpec, class_values: torch.Tensor):
        super().__init__()
        self.spec = spec
        h, z, s, p = spec.hidden, spec.latent, spec.n_force_classes, spec.n_parts
        if len(class_values) != s:
            raise ValueError(f"{len(class_values)} class values for {s} force classes")
        self.register_buffer("class_values", torch.as_tensor(class_values, dtype=torch.float32))
        radius = [r / spec.coord_scale_m for r in spec.sa_radius_m]
        self.object_encoder = PointNet2Encoder(6, h, h, spec.sa_points, radius, spec.sa_neighbours)
        self.part_embedding = nn.Embedding(p, h)

        self.contact_encoder = PointMLP(h + 1, h, h)
        self.part_encoder = PointMLP(h + z + h, h, h)
        self.force_encoder = PointMLP(h + 1 + h + s, h, h)
        self.contact_latent = LatentHead(h, spec.neurons, z)
        self.part_latent = LatentHead(h, spec.neurons, z)
        self.force_latent = LatentHead(h, spec.neurons, z)

        self.contact_decoder = PointMLP(h + z, h, 1)
        self.part_decoder = PointMLP(h + z + z + 1, h, p)
        self.force_context = PointMLP(h + 1 + h, h, h)
        self.force_decoder = PointMLP(h + z + h + 1 + h + h + 1, h, s)

    # ------------------------------------------------------------------ pieces

    def object_features(self, xyz: torch.Tensor, normals: torch.Tensor, gravity: torch.Tensor) -> torch.Tensor:
        """Per-point object features (B, N, h) of points (m), normals and gravity (B, 3)."""
        g = gravity / gravity.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        feat = torch.cat([normals, g.unsqueeze(1).expand(-1, xyz.shape[1], -1)], -1)
        return self.object_encoder(xyz / self.spec.coord_scale_m, feat)

    @staticmethod
    def _tile(z: torch.Tensor, n: int) -> torch.Tensor:
        return z.unsqueeze(1).expand(-1, n, -1)

    def encode_contact(self, cond, contact) -> tuple[torch.Tensor, torch.Tensor]:
        """The contact latent's posterior (mean, log std), (B, z) each, of a contact map (B, N)."""
        _, g_c = self.contact_encoder(torch.cat([cond, contact.unsqueeze(-1)], -1))
        return self.contact_latent(g_c)

    def encode_part(self, cond, z_c, part_embedded) -> tuple[torch.Tensor, torch.Tensor]:
        """The part latent's posterior (mean, log std), (B, z) each, of an embedded part
        map (B, N, h) given the contact latent z_c (B, z)."""
        _, g_h = self.part_encoder(torch.cat([cond, self._tile(z_c, cond.shape[1]), part_embedded], -1))
        return self.part_latent(g_h)

    def decode_contact(self, cond, z_c):
        logit, _ = self.contact_decoder(torch.cat([cond, self._tile(z_c, cond.shape[1])], -1))
        return torch.sigmoid(logit.squeeze(-1))

    def decode_part(self, cond, z_h, z_c, contact):
        n = cond.shape[1]
        x = torch.cat([cond, self._tile(z_h, n), self._tile(z_c, n), contact.unsqueeze(-1)], -1)
        logits, _ = self.part_decoder(x)
        return logits

    def decode_force(self, cond, z_f, part, contact):
        n = cond.shape[1]
        maps = torch.cat([cond, contact.unsqueeze(-1), self.part_embedding(part)], -1)
        context, _ = self.force_context(maps)
        # the point's own part region: its context pooled over the points of the same
        # part weighted by their contact values, and the region's size log(1 + sum C)
        member = F.one_hot(part, self.spec.n_parts).to(cond.dtype)  # (B, N, P)
        weight = member * contact.unsqueeze(-1)
        mass = weight.sum(1)  # (B, P)
        pooled = weight.transpose(1, 2) @ context / mass.clamp_min(1e-6).unsqueeze(-1)  # (B, P, h)
        region = member @ pooled  # (B, N, h)
        size = member @ torch.log1p(mass).unsqueeze(-1)  # (B, N, 1)
        x = torch.cat([maps, self._tile(z_f, n), self._tile(context.mean(1), n), region, size], -1)
        logits, _ = self.force_decoder(x)
        return logits

    def expected_force(self, force_logits: torch.Tensor) -> torch.Tensor:
        """F_i = sum_k softmax(logits)_ik v_k (N), differentiable."""
        return torch.softmax(force_logits, -1) @ self.class_values

    # ------------------------------------------------------------------ training

    def forward(self, xyz, normals, gravity, contact, part, force_class) -> dict[str, torch.Tensor]:
        """Posteriors and teacher-forced reconstructions of a batch of true maps."""
        cond = self.object_features(xyz, normals, gravity)
        e_part = self.part_embedding(part)
        mu_c, ls_c = self.encode_contact(cond, contact)
        z_c = mu_c + torch.randn_like(mu_c) * ls_c.exp()
        mu_h, ls_h = self.encode_part(cond, z_c, e_part)
        z_h = mu_h + torch.randn_like(mu_h) * ls_h.exp()
        onehot = F.one_hot(force_class, self.spec.n_force_classes).to(cond.dtype)
        _, g_f = self.force_encoder(torch.cat([cond, contact.unsqueeze(-1), e_part, onehot], -1))
        mu_f, ls_f = self.force_latent(g_f)
        z_f = mu_f + torch.randn_like(mu_f) * ls_f.exp()

        force_logits = self.decode_force(cond, z_f, part, contact)
        return {
            "mean_contact": mu_c, "logstd_contact": ls_c,
            "mean_part": mu_h, "logstd_part": ls_h,
            "mean_force": mu_f, "logstd_force": ls_f,
            "contact": self.decode_contact(cond, z_c),
            "part_logits": self.decode_part(cond, z_h, z_c, contact),
            "force_logits": force_logits,
            "force": self.expected_force(force_logits),
        }

    @torch.no_grad()
    def posterior(self, xyz, normals, gravity, contact, part) -> dict[str, torch.Tensor]:
        """The contact and part maps decoded at the posterior means the encoders give
        from the true ``contact`` (B, N) and ``part`` (B, N) maps, and those latents'
        KL to the prior (B,) nats: what the latents carry. A latent that has collapsed
        (KL near 0) decodes the prior's map whatever the true one."""
        cond = self.object_features(xyz, normals, gravity)
        mu_c, ls_c = self.encode_contact(cond, contact)
        mu_h, ls_h = self.encode_part(cond, mu_c, self.part_embedding(part))
        part_logits = self.decode_part(cond, mu_h, mu_c, contact)
        return {
            "contact": self.decode_contact(cond, mu_c),
            "part_logits": part_logits,
            "part": part_logits.argmax(-1),
            "kl_contact": kl_normal(mu_c, ls_c),
            "kl_part": kl_normal(mu_h, ls_h),
        }

    # ------------------------------------------------------------------ sampling

    def latent(self, b: int, generator: torch.Generator | None, device, zero: bool = False) -> torch.Tensor:
        if zero:
            return torch.zeros(b, self.spec.latent, device=device)
        return torch.randn(b, self.spec.latent, generator=generator, device=device)

    @torch.no_grad()
    def sample(
        self,
        xyz,
        normals,
        gravity,
        generator: torch.Generator | None = None,
        contact: torch.Tensor | None = None,
        part: torch.Tensor | None = None,
        zero: bool = False,
    ) -> dict[str, torch.Tensor]:
        """Maps drawn from the prior (``zero``: at the prior's mean, z = 0).

        A given ``contact`` map fixes the contact stage (its posterior mean is the
        part stage's z_c) and a given ``part`` map the part stage, so that the later
        stages can be evaluated on the true earlier maps.
        """
        cond = self.object_features(xyz, normals, gravity)
        b, dev = cond.shape[0], cond.device
        z_c, z_h, z_f = (self.latent(b, generator, dev, zero) for _ in range(3))
        if contact is None:
            contact_map = self.decode_contact(cond, z_c)
        else:
            contact_map = contact
            z_c, _ = self.encode_contact(cond, contact)
        part_logits = self.decode_part(cond, z_h, z_c, contact_map)
        part_map = part_logits.argmax(-1) if part is None else part
        force_logits = self.decode_force(cond, z_f, part_map, contact_map)
        return {
            "contact": contact_map,
            "part_logits": part_logits,
            "part": part_map,
            "force_logits": force_logits,
            "force_class": force_logits.argmax(-1),
            "force": self.expected_force(force_logits),
        }
