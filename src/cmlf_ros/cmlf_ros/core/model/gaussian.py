"""Diagonal Gaussians: Bayesian integration (product of Gaussians) and KL divergence."""
from __future__ import annotations

import torch
from torch import Tensor


def gaussian_product(mu_a: Tensor, var_a: Tensor, mu_b: Tensor, var_b: Tensor,
                     weight_b: Tensor | float = 1.0) -> tuple[Tensor, Tensor]:
    """Precision-weighted product N(mu_a, var_a) * N(mu_b, var_b)^weight_b (renormalised).

    With weight 1 this is the exact product of the two densities:
    1/var = 1/var_a + 1/var_b, mu = var * (mu_a/var_a + mu_b/var_b).
    weight_b scales the precision of the second factor (0 = ignore it).
    """
    prec_a = 1.0 / var_a
    prec_b = weight_b / var_b
    var = 1.0 / (prec_a + prec_b)
    mu = var * (mu_a * prec_a + mu_b * prec_b)
    return mu, var


def masked_product(mu_prior: Tensor, var_prior: Tensor, mu_obs: Tensor, var_obs: Tensor,
                   mask: Tensor) -> tuple[Tensor, Tensor]:
    """Bayesian update of the prior with an observation where mask (B,) is true; prior elsewhere."""
    w = mask.to(mu_prior.dtype).unsqueeze(-1)
    # weight 0 -> prec_b = 0 -> exactly the prior (no NaN even if var_obs is odd)
    return gaussian_product(mu_prior, var_prior, mu_obs, var_obs, w)


def kl_diag(mu_q: Tensor, var_q: Tensor, mu_p: Tensor, var_p: Tensor) -> Tensor:
    """KL(N(mu_q, var_q) || N(mu_p, var_p)) summed over the last dim."""
    return 0.5 * (torch.log(var_p) - torch.log(var_q) + (var_q + (mu_q - mu_p) ** 2) / var_p - 1.0).sum(-1)


def precision_share(var_total: Tensor, var_b: Tensor, weight_b: Tensor | float) -> Tensor:
    """Mean (over the last dim) share of the total precision contributed by factor b."""
    return ((weight_b / var_b) * var_total).mean(-1)
