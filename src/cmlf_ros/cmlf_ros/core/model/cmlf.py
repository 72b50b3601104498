"""The Cross-Modal Latent Filter (DESIGN.md section 7; paper Results 2.1, Supplementary S1).

All four variants share one implementation:

* streams: ``("V", "T")`` for w-cm / wo-cm (separate visual and tactile latents), ``("S",)``
  for joint / baseline (one shared latent fed by both encoders as a product of experts);
* per stream a directly observable latent z and (unless baseline) an indirectly
  observable latent y, predicted by an LSTM over z_{t-1} (vision) or [z_{t-1}, a_{t-1}]
  (touch / shared) and - for w-cm - fused with the cross-modal prior of the other
  modality's y by a (weighted) product of Gaussians;
* a shared transition MLP on [z_{t-1} (all streams), y_t (all streams), a_t] gives the
  prior on z_t; the posterior is its product with the encoder's Gaussian, or the prior
  alone where the observation is missing (predict-only).

Encoding is done for all frames of a batch in one call (``encode``); only the
recurrent part (``step``) runs per time step, and the online filter
(:mod:`.filter`) calls exactly the same ``step``.

Inputs are in SI units (vision: gray in [0,1], depth in m clipped to [0,1]; touch:
the 80x80 window in N / N*m); per-channel min-max normalisation from the training
split is stored in the model's buffers and applied inside (``normalise_*``).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor, nn
from torch.nn import functional as F

from .config import ModelConfig
from .gaussian import gaussian_product, kl_diag, masked_product, precision_share
from .networks import ConvDecoder, ConvEncoder, GaussianHead, MLPGaussian


@dataclass
class FilterState:
    """Recurrent state of a batch of filters after step t-1."""
    t: int
    z_mu: dict[str, Tensor]
    z_var: dict[str, Tensor]
    z_in: dict[str, Tensor]          # z_{t-1} fed forward (a sample when training, else the mean)
    h: dict[str, Tensor] = field(default_factory=dict)
    c: dict[str, Tensor] = field(default_factory=dict)
    a_prev: Tensor | None = None


class CMLF(nn.Module):
    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        c = cfg
        self.streams: tuple[str, ...] = ("V", "T") if c.separate else ("S",)
        self.zdim = c.n_z if c.separate else 2 * c.n_z
        self.ydim = c.n_y if c.separate else 2 * c.n_y
        vc, vh, vw = c.visual_shape
        th, tw = c.tactile_shape
        # normalisation (per-channel min-max, training split); identity until set
        self.register_buffer("vis_min", torch.zeros(vc))
        self.register_buffer("vis_scale", torch.ones(vc))
        self.register_buffer("tac_min", torch.zeros(tw))
        self.register_buffer("tac_scale", torch.ones(tw))
        self.vis_hw = (vh // c.visual_pool, vw // c.visual_pool)
        self.tac_hw = (th // c.tactile_pool, tw // c.tactile_pool)
        self.enc_v = ConvEncoder(vc, self.vis_hw, c.visual_channels, self.zdim, c.min_var, c.max_var)
        self.enc_t = ConvEncoder(1, self.tac_hw, c.tactile_channels, self.zdim, c.min_var, c.max_var)
        self.dec_v = ConvDecoder(self.zdim, vc, self.vis_hw, c.visual_channels)
        self.dec_t = ConvDecoder(self.zdim, 1, self.tac_hw, c.tactile_channels)
        ns = len(self.streams)
        if c.hierarchical:
            self.lstm = nn.ModuleDict()
            self.y_head = nn.ModuleDict()
            self.y_prior = nn.ModuleDict()
            for s in self.streams:
                in_dim = self.zdim + (c.action_dim if s != "V" else 0)
                self.lstm[s] = nn.LSTMCell(in_dim, c.lstm_hidden)
                self.y_head[s] = GaussianHead(c.lstm_hidden, self.ydim, c.min_var, c.max_var)
                self.y_prior[s] = MLPGaussian(c.embed_dim + c.action_dim, c.mlp_hidden, self.ydim,
                                              c.min_var, c.max_var)
            self.embedding = nn.Embedding(c.num_objects, c.embed_dim)
        if c.cross_modal:
            self.cm_t2v = MLPGaussian(c.n_y, c.mlp_hidden, c.n_y, c.min_var, c.max_var)
            self.cm_v2t = MLPGaussian(c.n_y, c.mlp_hidden, c.n_y, c.min_var, c.max_var)
        trans_in = ns * self.zdim + (ns * self.ydim if c.hierarchical else 0) + c.action_dim
        self.transition = MLPGaussian(trans_in, c.mlp_hidden, ns * self.zdim, c.min_var, c.max_var)
        # 0 until the cross-modal connections are switched on during training; 1 afterwards
        self.register_buffer("cm_gate", torch.tensor(1.0 if c.cross_modal else 0.0))

    # ------------------------------------------------------------------ inputs
    def set_normalisation(self, vis_min, vis_max, tac_min, tac_max) -> None:
        """Per-channel min-max from the training split (arrays of shape (C,) and (80,))."""
        def scale(lo, hi):
            s = torch.as_tensor(hi, dtype=torch.float32) - torch.as_tensor(lo, dtype=torch.float32)
            return torch.where(s > 1e-8, s, torch.ones_like(s))
        self.vis_min.copy_(torch.as_tensor(vis_min, dtype=torch.float32))
        self.vis_scale.copy_(scale(vis_min, vis_max))
        self.tac_min.copy_(torch.as_tensor(tac_min, dtype=torch.float32))
        self.tac_scale.copy_(scale(tac_min, tac_max))

    def normalise_visual(self, x: Tensor) -> Tensor:
        """(..., C, H, W) SI -> normalised."""
        return (x - self.vis_min[:, None, None]) / self.vis_scale[:, None, None]

    def normalise_tactile(self, x: Tensor) -> Tensor:
        """(..., 80 samples, 80 channels) SI -> normalised (per channel = per column)."""
        return (x - self.tac_min) / self.tac_scale

    def pool_visual(self, xn: Tensor) -> Tensor:
        """(N, C, H, W) normalised -> (N, C, H/p, W/p)."""
        p = self.cfg.visual_pool
        return F.avg_pool2d(xn, p) if p > 1 else xn

    def pool_tactile(self, xn: Tensor) -> Tensor:
        """(N, 80, 80) normalised -> (N, 1, 80/p, 80/p)."""
        p = self.cfg.tactile_pool
        xn = xn.unsqueeze(1)
        return F.avg_pool2d(xn, p) if p > 1 else xn

    def prepare(self, vis_si: Tensor, tac_si: Tensor) -> tuple[Tensor, Tensor]:
        """SI observations (N,C,H,W), (N,80,80) -> pooled normalised encoder inputs."""
        return (self.pool_visual(self.normalise_visual(vis_si)),
                self.pool_tactile(self.normalise_tactile(tac_si)))

    def encode(self, vis_p: Tensor, tac_p: Tensor) -> dict[str, tuple[Tensor, Tensor]]:
        """Encoder Gaussians for a flat batch of pooled normalised frames."""
        return {"V": self.enc_v(vis_p), "T": self.enc_t(tac_p)}

    # ------------------------------------------------------------------ recurrence
    def initial_state(self, batch: int, device=None) -> FilterState:
        dev = device if device is not None else self.vis_min.device
        zeros = lambda d: torch.zeros(batch, d, device=dev)  # noqa: E731
        st = FilterState(t=0, z_mu={}, z_var={}, z_in={}, a_prev=zeros(self.cfg.action_dim))
        for s in self.streams:
            st.z_mu[s] = zeros(self.zdim)
            st.z_var[s] = torch.ones(batch, self.zdim, device=dev)
            st.z_in[s] = zeros(self.zdim)
            if self.cfg.hierarchical:
                st.h[s] = zeros(self.cfg.lstm_hidden)
                st.c[s] = zeros(self.cfg.lstm_hidden)
        return st

    def step(self, st: FilterState, enc: dict[str, tuple[Tensor, Tensor]], mask: dict[str, Tensor],
             a_t: Tensor, sample: bool = False, cm_gate: float | None = None
             ) -> tuple[FilterState, dict[str, Tensor]]:
        """One filter step for a batch. enc["V"/"T"] = encoder (mu, var) of (B, zdim);
        mask["V"/"T"] = (B,) bool, observation present. cm_gate overrides the model's
        cross-modal gate (0 = connections off). Returns the new state and outputs."""
        c = self.cfg
        out: dict[str, Tensor] = {}
        B = a_t.shape[0]
        new = FilterState(t=st.t + 1, z_mu={}, z_var={}, z_in={}, a_prev=a_t)
        y_mu: dict[str, Tensor] = {}
        y_var: dict[str, Tensor] = {}
        if c.hierarchical:
            y_lmu, y_lvar = {}, {}
            for s in self.streams:
                inp = st.z_in[s] if s == "V" else torch.cat([st.z_in[s], st.a_prev], -1)
                h, cc = self.lstm[s](inp, (st.h[s], st.c[s]))
                new.h[s], new.c[s] = h, cc
                y_lmu[s], y_lvar[s] = self.y_head[s](h)
                out[f"y{s}_lstm_mu"], out[f"y{s}_lstm_var"] = y_lmu[s], y_lvar[s]
            if c.cross_modal:
                w = (self.cm_gate if cm_gate is None else cm_gate) * c.cm_weight
                t2v_mu, t2v_var = self.cm_t2v(y_lmu["T"])
                v2t_mu, v2t_var = self.cm_v2t(y_lmu["V"])
                y_mu["V"], y_var["V"] = gaussian_product(y_lmu["V"], y_lvar["V"], t2v_mu, t2v_var, w)
                y_mu["T"], y_var["T"] = gaussian_product(y_lmu["T"], y_lvar["T"], v2t_mu, v2t_var, w)
                out["t2v_weight"] = precision_share(y_var["V"], t2v_var, w)
                out["v2t_weight"] = precision_share(y_var["T"], v2t_var, w)
            else:
                y_mu, y_var = y_lmu, y_lvar
            y_in = {}
            for s in self.streams:
                out[f"y{s}_mu"], out[f"y{s}_var"] = y_mu[s], y_var[s]
                y_in[s] = y_mu[s] + torch.randn_like(y_mu[s]) * y_var[s].sqrt() if sample else y_mu[s]
        if "t2v_weight" not in out:
            out["t2v_weight"] = torch.zeros(B, device=a_t.device)
            out["v2t_weight"] = torch.zeros(B, device=a_t.device)
        # transition prior on z_t
        if st.t == 0:
            pri = {s: (torch.zeros(B, self.zdim, device=a_t.device), torch.ones(B, self.zdim, device=a_t.device))
                   for s in self.streams}
        else:
            parts = [st.z_in[s] for s in self.streams]
            if c.hierarchical:
                parts += [y_in[s] for s in self.streams]
            d_mu, p_var = self.transition(torch.cat(parts + [a_t], -1))
            d_mu, p_var = d_mu.split(self.zdim, -1), p_var.split(self.zdim, -1)
            pri = {s: (st.z_in[s] + d_mu[i], p_var[i]) for i, s in enumerate(self.streams)}
        # Bayesian integration with the encoders (predict-only where missing)
        for s in self.streams:
            mu, var = pri[s]
            out[f"z{s}_prior_mu"], out[f"z{s}_prior_var"] = mu, var
            for m in (("V", "T") if s == "S" else (s,)):
                mu, var = masked_product(mu, var, enc[m][0], enc[m][1], mask[m])
            out[f"z{s}_mu"], out[f"z{s}_var"] = mu, var
            new.z_mu[s], new.z_var[s] = mu, var
            new.z_in[s] = mu + torch.randn_like(mu) * var.sqrt() if sample else mu
            out[f"z{s}_in"] = new.z_in[s]
        feat_mu, feat_var = self._features(out)
        out["feat_mu"], out["feat_var"] = feat_mu, feat_var
        return new, out

    def _features(self, out: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """Latent the property alignment reads: [y^V, y^T] (separate), y (joint), z (baseline);
        with align_on = "zy": [z^V, y^V, z^T, y^T] (separate), [z, y] (joint)."""
        if self.cfg.hierarchical and self.cfg.align_on == "zy":
            keys = [k for s in self.streams for k in (f"z{s}", f"y{s}")]
            return (torch.cat([out[f"{k}_mu"] for k in keys], -1), torch.cat([out[f"{k}_var"] for k in keys], -1))
        if self.cfg.hierarchical:
            return (torch.cat([out[f"y{s}_mu"] for s in self.streams], -1),
                    torch.cat([out[f"y{s}_var"] for s in self.streams], -1))
        return out["zS_mu"], out["zS_var"]

    # ------------------------------------------------------------------ batched pass
    def forward_sequence(self, vis_p: Tensor, tac_p: Tensor, action: Tensor, mask_v: Tensor, mask_t: Tensor,
                         sample: bool = False, cm_gate: float | None = None) -> dict[str, Tensor]:
        """Batched filter over whole sequences.

        vis_p (B,T,C,h,w) / tac_p (B,T,1,h,w): pooled normalised inputs (see ``prepare``);
        action (B,T,3) = a_t (the action at or before t_k); mask_v / mask_t (B,T) bool.
        Returns every step output stacked to (B,T,...).
        """
        B, T = action.shape[:2]
        enc = self.encode(vis_p.flatten(0, 1), tac_p.flatten(0, 1))
        enc = {m: (mu.view(B, T, -1), var.view(B, T, -1)) for m, (mu, var) in enc.items()}
        st = self.initial_state(B, action.device)
        outs: list[dict[str, Tensor]] = []
        for t in range(T):
            e = {m: (enc[m][0][:, t], enc[m][1][:, t]) for m in enc}
            st, o = self.step(st, e, {"V": mask_v[:, t], "T": mask_t[:, t]}, action[:, t], sample, cm_gate)
            outs.append(o)
        res = {k: torch.stack([o[k] for o in outs], 1) for k in outs[0]}
        for m in enc:
            res[f"enc{m}_mu"], res[f"enc{m}_var"] = enc[m]
        return res

    def decode(self, res: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """Reconstructions (B,T,C,h,w), (B,T,1,h,w) from the z fed forward."""
        zv = res["zV_in"] if "zV_in" in res else res["zS_in"]
        zt = res["zT_in"] if "zT_in" in res else res["zS_in"]
        B, T = zv.shape[:2]
        rv = self.dec_v(zv.flatten(0, 1))
        rt = self.dec_t(zt.flatten(0, 1))
        return rv.view(B, T, *rv.shape[1:]), rt.view(B, T, *rt.shape[1:])

    def elbo_terms(self, vis_p: Tensor, tac_p: Tensor, action: Tensor, mask_v: Tensor, mask_t: Tensor,
                   obj_index: Tensor, recon_sigma: float = 0.1, recon_frac: float = 1.0) -> dict[str, Tensor]:
        """Negative-ELBO terms per step (averaged over batch and time): recon_v, recon_t, kl_z, kl_y.
        recon_frac < 1 decodes only a random subset of the steps (unbiased, cheaper)."""
        res = self.forward_sequence(vis_p, tac_p, action, mask_v, mask_t, sample=True)
        mv, mt = mask_v.float(), mask_t.float()
        T = action.shape[1]
        if recon_frac < 1.0:
            # unbiased estimate of the reconstruction term from a random subset of steps
            k = max(1, int(round(recon_frac * T)))
            ti = torch.randperm(T, device=action.device)[:k].sort().values
            sub = {key: res[key][:, ti] for key in ("zV_in", "zT_in", "zS_in") if key in res}
            rv, rt = self.decode(sub)
            vis_p, tac_p, mv_r, mt_r, scale = vis_p[:, ti], tac_p[:, ti], mv[:, ti], mt[:, ti], T / k
        else:
            rv, rt = self.decode(res)
            mv_r, mt_r, scale = mv, mt, 1.0
        inv = 0.5 / recon_sigma ** 2
        rec_v = scale * (((rv - vis_p) ** 2).flatten(2).sum(-1) * inv * mv_r).sum() / mv.numel()
        rec_t = scale * (((rt - tac_p) ** 2).flatten(2).sum(-1) * inv * mt_r).sum() / mt.numel()
        kl_z = sum(kl_diag(res[f"z{s}_mu"], res[f"z{s}_var"], res[f"z{s}_prior_mu"], res[f"z{s}_prior_var"])
                   for s in self.streams).mean()
        terms = {"recon_v": rec_v, "recon_t": rec_t, "kl_z": kl_z}
        if self.cfg.hierarchical:
            B, T = action.shape[:2]
            emb = self.embedding(obj_index).unsqueeze(1).expand(B, T, -1)
            pin = torch.cat([emb, action], -1)
            kl_y = 0.0
            for s in self.streams:
                p_mu, p_var = self.y_prior[s](pin)
                kl_y = kl_y + kl_diag(res[f"y{s}_mu"], res[f"y{s}_var"], p_mu, p_var)
            terms["kl_y"] = kl_y.mean()
        else:
            terms["kl_y"] = torch.zeros((), device=action.device)
        return terms

    def forward(self, vis_p: Tensor, tac_p: Tensor, action: Tensor, mask_v: Tensor, mask_t: Tensor,
                obj_index: Tensor, recon_sigma: float = 0.1, recon_frac: float = 1.0) -> dict[str, Tensor]:
        """Training forward (what DistributedDataParallel wraps): the negative-ELBO terms."""
        return self.elbo_terms(vis_p, tac_p, action, mask_v, mask_t, obj_index, recon_sigma, recon_frac)
