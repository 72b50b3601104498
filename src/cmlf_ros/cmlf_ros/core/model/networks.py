"""Building blocks: conv encoders q(z|o), deconv decoders p(o|z), MLP heads."""
from __future__ import annotations

import math

import torch
from torch import Tensor, nn
from torch.nn import functional as F


def to_var(raw: Tensor, min_var: float, max_var: float) -> Tensor:
    return torch.clamp(F.softplus(raw) + min_var, max=max_var)


class GaussianHead(nn.Module):
    """Linear layer producing a diagonal Gaussian (mean, variance)."""

    def __init__(self, in_dim: int, out_dim: int, min_var: float, max_var: float):
        super().__init__()
        self.lin = nn.Linear(in_dim, 2 * out_dim)
        self.out_dim, self.min_var, self.max_var = out_dim, min_var, max_var

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        mu, raw = self.lin(x).chunk(2, dim=-1)
        return mu, to_var(raw, self.min_var, self.max_var)


class MLPGaussian(nn.Module):
    def __init__(self, in_dim: int, hidden: int, out_dim: int, min_var: float, max_var: float):
        super().__init__()
        self.body = nn.Sequential(nn.Linear(in_dim, hidden), nn.ELU(), nn.Linear(hidden, hidden), nn.ELU())
        self.head = GaussianHead(hidden, out_dim, min_var, max_var)

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        return self.head(self.body(x))


def _conv_out(size: int, n: int) -> int:
    for _ in range(n):
        size = (size + 2 * 1 - 3) // 2 + 1
    return size


class ConvEncoder(nn.Module):
    """Stride-2 3x3 conv stack -> diagonal Gaussian over the latent."""

    def __init__(self, in_ch: int, hw: tuple[int, int], channels: tuple[int, ...], out_dim: int,
                 min_var: float, max_var: float):
        super().__init__()
        layers: list[nn.Module] = []
        c = in_ch
        for ch in channels:
            layers += [nn.Conv2d(c, ch, 3, stride=2, padding=1), nn.ELU()]
            c = ch
        self.conv = nn.Sequential(*layers)
        h, w = _conv_out(hw[0], len(channels)), _conv_out(hw[1], len(channels))
        self.head = GaussianHead(c * h * w, out_dim, min_var, max_var)

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        return self.head(self.conv(x).flatten(1))


class ConvDecoder(nn.Module):
    """Latent -> image (mean of a Gaussian) at the encoder's input resolution (mirror of ConvEncoder)."""

    def __init__(self, in_dim: int, out_ch: int, hw: tuple[int, int], channels: tuple[int, ...]):
        super().__init__()
        n = len(channels)
        self.hw = hw
        self.h0, self.w0 = math.ceil(hw[0] / 2 ** n), math.ceil(hw[1] / 2 ** n)
        rev = list(channels[::-1])
        self.c0 = rev[0]
        self.fc = nn.Linear(in_dim, self.c0 * self.h0 * self.w0)
        layers: list[nn.Module] = []
        c = self.c0
        for ch in rev[1:]:
            layers += [nn.ConvTranspose2d(c, ch, 4, stride=2, padding=1), nn.ELU()]
            c = ch
        layers += [nn.ConvTranspose2d(c, out_ch, 4, stride=2, padding=1)]
        self.deconv = nn.Sequential(*layers)

    def forward(self, z: Tensor) -> Tensor:
        x = F.elu(self.fc(z)).view(-1, self.c0, self.h0, self.w0)
        x = self.deconv(x)
        # linear output (Gaussian mean): a sigmoid saturates on the mostly-zero masked images and the
        # vision decoder then collapses to "all background"
        return x[..., : self.hw[0], : self.hw[1]]
