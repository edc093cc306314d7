"""A PointNet++-style encoder of object points and normals, in plain torch (CPU or GPU).

Farthest-point sampling, ball grouping and three-nearest-neighbour interpolation are
written with torch ops (no compiled extension), so the model runs wherever torch
does. The layout follows ContactGen's ``Pointnet2`` (Qi et al. 2017's single-scale
segmentation network): two set-abstraction levels, a global one, and feature
propagation back to every input point, which gets a feature vector of ``out_dim``.

Index computations (sampling, grouping, interpolation weights) carry no gradient;
the features do. Sampling starts at point 0 and grouping depends on distances only,
so the encoder is deterministic, and its neighbourhoods do not change when the
cloud is rotated.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

#: Largest distance matrix built at once (elements); bigger batches are chunked.
_CHUNK_ELEMENTS = 1 << 24


def gather(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``x[b, idx[b, ...]]``: (B, N, C) indexed by (B, ...) -> (B, ..., C)."""
    b = x.shape[0]
    flat = idx.reshape(b, -1)
    out = torch.gather(x, 1, flat.unsqueeze(-1).expand(-1, -1, x.shape[-1]))
    return out.reshape(*idx.shape, x.shape[-1])


@torch.no_grad()
def farthest_point_sample(xyz: torch.Tensor, m: int) -> torch.Tensor:
    """Indices (B, m) of m farthest-point samples of each cloud (B, N, 3), from point 0.

    Each step adds the point farthest from those chosen so far; the distances are
    updated in place, coordinate by coordinate (the loop over m is sequential).
    """
    b, n, _ = xyz.shape
    p = xyz.detach().permute(2, 0, 1).contiguous()  # (3, B, N)
    idx = torch.zeros(b, m, dtype=torch.long, device=xyz.device)
    dist = torch.full((b, n), float("inf"), dtype=xyz.dtype, device=xyz.device)
    last = torch.zeros(b, 1, dtype=torch.long, device=xyz.device)
    d = torch.empty_like(dist)
    tmp = torch.empty_like(dist)
    for k in range(m):
        idx[:, k] = last[:, 0]
        torch.sub(p[0], p[0].gather(1, last), out=d)
        d.mul_(d)
        for c in (1, 2):
            torch.sub(p[c], p[c].gather(1, last), out=tmp)
            d.addcmul_(tmp, tmp)
        torch.minimum(dist, d, out=dist)
        last = dist.argmax(-1, keepdim=True)
    return idx


def _chunks(b: int, rows: int, cols: int) -> int:
    return max(1, _CHUNK_ELEMENTS // max(1, rows * cols))


@torch.no_grad()
def ball_group(xyz: torch.Tensor, centres: torch.Tensor, radius: float, k: int) -> torch.Tensor:
    """Indices (B, m, k): for each centre, its k nearest points within ``radius``.

    Where fewer than k points lie in the ball, the rest repeat the nearest (the
    centre itself, when the centres are points of the cloud), as PointNet++'s
    ball query pads with its first point.
    """
    b, n, _ = xyz.shape
    m = centres.shape[1]
    k = min(k, n)
    step = _chunks(b, m, n)
    out = []
    for s in range(0, b, step):
        d = torch.cdist(centres[s : s + step], xyz[s : s + step])  # (b', m, n)
        dist, idx = torch.topk(d, k, dim=-1, largest=False, sorted=True)
        far = dist > radius
        idx = torch.where(far, idx[..., :1].expand_as(idx), idx)
        out.append(idx)
    return torch.cat(out)


@torch.no_grad()
def three_nn(xyz: torch.Tensor, known: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The 3 nearest ``known`` points (B, S, 3) of each point (B, N, 3) and their
    inverse-distance weights (summing to 1): indices and weights, (B, N, 3) each."""
    b, n, _ = xyz.shape
    kk = min(3, known.shape[1])
    step = _chunks(b, n, known.shape[1])
    idxs, weights = [], []
    for s in range(0, b, step):
        d = torch.cdist(xyz[s : s + step], known[s : s + step])
        dist, idx = torch.topk(d, kk, dim=-1, largest=False, sorted=True)
        w = 1.0 / (dist**2 + 1e-8)
        idxs.append(idx)
        weights.append(w / w.sum(-1, keepdim=True))
    return torch.cat(idxs), torch.cat(weights)


class _ChannelLastConv:
    """A 1x1 convolution applied to channel-last input (..., c_in) -> (..., c_out), as a
    matrix product: the same weights (and state dict) as the convolution it extends,
    without the transposes and the convolution kernel's overhead on many points."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.linear(x, self.weight.flatten(1), self.bias)


class PointConv1d(_ChannelLastConv, nn.Conv1d):
    """``nn.Conv1d(c_in, c_out, 1)`` on channel-last input (B, N, c_in) -> (B, N, c_out)."""


class PointConv2d(_ChannelLastConv, nn.Conv2d):
    """``nn.Conv2d(c_in, c_out, 1)`` on channel-last input (B, m, k, c_in) -> (B, m, k, c_out)."""


class _ChannelLastNorm:
    """Batch normalisation over every axis but the last (the channels), as the
    batch norm it extends normalises a channel-first tensor: the same statistics,
    running averages and state dict."""

    def _check_input_dim(self, x: torch.Tensor) -> None:
        if x.dim() != 2:
            raise ValueError(f"expected the flattened (rows, channels) input, got {x.dim()} dimensions")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return super().forward(x.reshape(-1, x.shape[-1])).reshape(x.shape)


class PointBatchNorm1d(_ChannelLastNorm, nn.BatchNorm1d):
    """``nn.BatchNorm1d(c)`` of channel-first (B, c, N), on channel-last (B, N, c)."""


class PointBatchNorm2d(_ChannelLastNorm, nn.BatchNorm2d):
    """``nn.BatchNorm2d(c)`` of channel-first (B, c, k, m), on channel-last (B, m, k, c)."""


def _mlp2d(channels: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for c_in, c_out in zip(channels[:-1], channels[1:]):
        layers += [PointConv2d(c_in, c_out, 1), PointBatchNorm2d(c_out), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


def _mlp1d(channels: list[int]) -> nn.Sequential:
    """A shared per-point MLP of channel-last input (B, N, channels[0])."""
    layers: list[nn.Module] = []
    for c_in, c_out in zip(channels[:-1], channels[1:]):
        layers += [PointConv1d(c_in, c_out, 1), PointBatchNorm1d(c_out), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


class SetAbstraction(nn.Module):
    """Sample m centres, group k neighbours in a ball, a shared MLP, max-pool.

    ``m = None`` groups all points into one (the global level).
    """

    def __init__(self, m: int | None, radius: float | None, k: int | None, c_in: int, mlp: list[int]):
        super().__init__()
        self.m, self.radius, self.k = m, radius, k
        self.mlp = _mlp2d([c_in + 3, *mlp])

    def forward(self, xyz: torch.Tensor, feat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """xyz (B, N, 3), feat (B, N, C) -> centres (B, m, 3), features (B, m, C')."""
        if self.m is None:
            centres = xyz.new_zeros(xyz.shape[0], 1, 3)
            grouped = torch.cat([xyz, feat], -1).unsqueeze(1)  # (B, 1, N, 3 + C)
        else:
            m = min(self.m, xyz.shape[1])
            centres = gather(xyz, farthest_point_sample(xyz, m))
            idx = ball_group(xyz, centres, self.radius, self.k)
            grouped = torch.cat([gather(xyz, idx) - centres.unsqueeze(2), gather(feat, idx)], -1)
        return centres, self.mlp(grouped).max(dim=2).values  # (B, m, k, C') -> (B, m, C')


class FeaturePropagation(nn.Module):
    """Interpolate coarse features onto finer points (3-NN), concatenate, shared MLP."""

    def __init__(self, c_in: int, mlp: list[int]):
        super().__init__()
        self.mlp = _mlp1d([c_in, *mlp])

    def forward(self, xyz, known, feat, known_feat):
        if known.shape[1] == 1:
            interp = known_feat.expand(-1, xyz.shape[1], -1)
        else:
            idx, w = three_nn(xyz, known)
            interp = (gather(known_feat, idx) * w.unsqueeze(-1)).sum(2)
        x = torch.cat([feat, interp], -1) if feat is not None else interp
        return self.mlp(x)


class PointNet2Encoder(nn.Module):
    """Per-point features (B, N, out_dim) of a cloud (B, N, 3) with features (B, N, c_in).

    ``sa_points``, ``sa_radius``, ``sa_neighbours``: centres, ball radius (in the
    cloud's units) and neighbours of the two sampled levels; ``hidden`` sets the widths
    (h, 2h, 4h, 8h as ContactGen's).
    """

    def __init__(
        self,
        c_in: int,
        hidden: int,
        out_dim: int,
        sa_points=(512, 128),
        sa_radius=(0.2, 0.4),
        sa_neighbours=(32, 32),
    ):
        super().__init__()
        h = hidden
        self.sa1 = SetAbstraction(sa_points[0], sa_radius[0], sa_neighbours[0], c_in, [h, 2 * h])
        self.sa2 = SetAbstraction(sa_points[1], sa_radius[1], sa_neighbours[1], 2 * h, [2 * h, 4 * h])
        self.sa3 = SetAbstraction(None, None, None, 4 * h, [4 * h, 8 * h])
        self.fp3 = FeaturePropagation(8 * h + 4 * h, [8 * h, 4 * h])
        self.fp2 = FeaturePropagation(4 * h + 2 * h, [4 * h, 2 * h])
        self.fp1 = FeaturePropagation(2 * h + 3 + c_in, [2 * h, h])
        self.head = _mlp1d([h, out_dim])

    def forward(self, xyz: torch.Tensor, feat: torch.Tensor) -> torch.Tensor:
        l1_xyz, l1 = self.sa1(xyz, feat)
        l2_xyz, l2 = self.sa2(l1_xyz, l1)
        l3_xyz, l3 = self.sa3(l2_xyz, l2)
        l2 = self.fp3(l2_xyz, l3_xyz, l2, l3)
        l1 = self.fp2(l1_xyz, l2_xyz, l1, l2)
        l0 = self.fp1(xyz, l1_xyz, torch.cat([xyz, feat], -1), l1)
        return self.head(l0)
