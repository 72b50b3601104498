"""CMLF model core: shapes, Gaussian product, online == batched, predict-only, ELBO decreases,
save/load round trip, bad files, alignment + unscented transform."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from cmlf_ros.core.model import (CMLF, CMLFFilter, ModelArtifactError, ObservationError, PropertyAlignment,
                                 gaussian_product, load_model, preset, save_model)
from cmlf_ros.core.model.gaussian import kl_diag

torch.set_num_threads(1)
B, T = 2, 6


def _data(seed=0, b=B, t=T):
    g = torch.Generator().manual_seed(seed)
    vis = torch.rand(b, t, 2, 128, 128, generator=g)
    tac = torch.rand(b, t, 80, 80, generator=g) * 3.0
    act = torch.rand(b, t, 3, generator=g)
    return vis, tac, act


def _tiny(variant="w-cm", seed=0):
    torch.manual_seed(seed)
    m = CMLF(preset("tiny", variant))
    m.set_normalisation(np.zeros(2), np.ones(2), np.zeros(80), np.full(80, 3.0))
    return m.eval()


def _batched(m, vis, tac, act, mv, mt):
    b, t = act.shape[:2]
    vp, tp = m.prepare(vis.flatten(0, 1), tac.flatten(0, 1))
    with torch.no_grad():
        return m.forward_sequence(vp.view(b, t, *vp.shape[1:]), tp.view(b, t, *tp.shape[1:]), act, mv, mt)


def test_gaussian_product_matches_closed_form():
    mu_a, var_a = torch.tensor([1.0, -2.0]), torch.tensor([1.0, 4.0])
    mu_b, var_b = torch.tensor([3.0, 0.0]), torch.tensor([1.0, 1.0])
    mu, var = gaussian_product(mu_a, var_a, mu_b, var_b)
    assert torch.allclose(var, torch.tensor([0.5, 0.8]))
    assert torch.allclose(mu, torch.tensor([2.0, -0.4]))
    # weight 0: the first factor unchanged; the density product is the normalised pointwise product
    mu0, var0 = gaussian_product(mu_a, var_a, mu_b, var_b, 0.0)
    assert torch.equal(mu0, mu_a) and torch.equal(var0, var_a)
    x = torch.linspace(-5, 5, 2001)
    pa = torch.exp(-(x - 1) ** 2 / 2)
    pb = torch.exp(-(x - 3) ** 2 / 2)
    p = pa * pb / (pa * pb).sum()
    assert abs(float((p * x).sum()) - 2.0) < 1e-3
    assert float(kl_diag(mu_a, var_a, mu_a, var_a)) == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("variant", ["w-cm", "wo-cm", "joint", "baseline"])
def test_shapes_and_online_equals_batched(variant):
    m = _tiny(variant)
    vis, tac, act = _data()
    mv = torch.ones(B, T, dtype=torch.bool)
    mv[0, 2] = False
    mt = torch.ones(B, T, dtype=torch.bool)
    mt[0, 4] = False
    res = _batched(m, vis, tac, act, mv, mt)
    D = m.cfg.latent_dim
    assert res["feat_mu"].shape == (B, T, D) and res["feat_var"].shape == (B, T, D)
    assert (res["feat_var"] > 0).all()
    f = CMLFFilter(m)
    f.reset()
    for t in range(T):
        o = f.step(vis[0, t].numpy() if mv[0, t] else None, tac[0, t].numpy() if mt[0, t] else None, act[0, t].numpy())
        assert o.step == t and o.visual_observed == bool(mv[0, t]) and o.tactile_observed == bool(mt[0, t])
        np.testing.assert_allclose(o.feature_mean, res["feat_mu"][0, t].numpy(), atol=1e-5)
        np.testing.assert_allclose(o.feature_var, res["feat_var"][0, t].numpy(), atol=1e-5)
        names = [n for s in m.streams for n in ((f"z{s}", f"y{s}") if m.cfg.hierarchical else (f"z{s}",))]
        assert sorted(o.latents) == sorted(names)
        for n in names:
            np.testing.assert_allclose(o.latents[n][0], res[f"{n}_mu"][0, t].numpy(), atol=1e-5)
            np.testing.assert_allclose(o.latents[n][1], res[f"{n}_var"][0, t].numpy(), atol=1e-5)
        for side, mean, var in (("V", o.visual_latent_mean, o.visual_latent_var),
                                ("T", o.tactile_latent_mean, o.tactile_latent_var)):
            s = side if side in m.streams else "S"
            ns = [f"z{s}"] + ([f"y{s}"] if m.cfg.hierarchical else [])
            np.testing.assert_allclose(mean, torch.cat([res[f"{n}_mu"][0, t] for n in ns]).numpy(), atol=1e-5)
            np.testing.assert_allclose(var, torch.cat([res[f"{n}_var"][0, t] for n in ns]).numpy(), atol=1e-5)
        np.testing.assert_allclose(o.t2v_prior_weight, float(res["t2v_weight"][0, t]), atol=1e-5)
        np.testing.assert_allclose(o.v2t_prior_weight, float(res["v2t_weight"][0, t]), atol=1e-5)
    if variant == "w-cm":
        assert 0.0 < o.t2v_prior_weight < 1.0 and 0.0 < o.v2t_prior_weight < 1.0
    else:
        assert o.t2v_prior_weight == 0.0
    # reset gives the same first step again
    f.reset()
    o0 = f.step(vis[0, 0].numpy(), tac[0, 0].numpy(), act[0, 0].numpy())
    np.testing.assert_allclose(o0.feature_mean, res["feat_mu"][0, 0].numpy(), atol=1e-5)


def test_predict_only_for_missing_modality():
    m = _tiny("w-cm")
    vis, tac, act = _data(1)
    mv = torch.ones(B, T, dtype=torch.bool)
    mv[:, 3] = False
    mt = torch.ones(B, T, dtype=torch.bool)
    res = _batched(m, vis, tac, act, mv, mt)
    # missing vision: posterior = transition prior for z^V; tactile still updated
    assert torch.allclose(res["zV_mu"][:, 3], res["zV_prior_mu"][:, 3])
    assert torch.allclose(res["zV_var"][:, 3], res["zV_prior_var"][:, 3])
    assert not torch.allclose(res["zT_mu"][:, 3], res["zT_prior_mu"][:, 3])
    # the missing frame's content does not matter
    vis2 = vis.clone()
    vis2[:, 3] = torch.rand_like(vis2[:, 3]) * 100
    res2 = _batched(m, vis2, tac, act, mv, mt)
    assert torch.allclose(res["feat_mu"], res2["feat_mu"])
    # and the observed step shrinks the variance relative to the prior
    assert (res["zV_var"][:, 2] < res["zV_prior_var"][:, 2]).all()


def test_cross_modal_gate_off_equals_wo_cm_path():
    m = _tiny("w-cm")
    vis, tac, act = _data(2)
    mv = torch.ones(B, T, dtype=torch.bool)
    vp, tp = m.prepare(vis.flatten(0, 1), tac.flatten(0, 1))
    vp, tp = vp.view(B, T, *vp.shape[1:]), tp.view(B, T, *tp.shape[1:])
    with torch.no_grad():
        off = m.forward_sequence(vp, tp, act, mv, mv, cm_gate=0.0)
        on = m.forward_sequence(vp, tp, act, mv, mv)
    assert torch.allclose(off["yV_mu"], off["yV_lstm_mu"]) and float(off["t2v_weight"].abs().max()) == 0.0
    assert not torch.allclose(on["yV_mu"], on["yV_lstm_mu"])


@pytest.mark.parametrize("variant", ["w-cm", "baseline"])
def test_elbo_decreases(variant):
    torch.manual_seed(0)
    m = CMLF(preset("tiny", variant)).train()
    vis, tac, act = _data(3, b=4, t=5)
    vp, tp = m.prepare(vis.flatten(0, 1), tac.flatten(0, 1))
    vp, tp = vp.view(4, 5, *vp.shape[1:]), tp.view(4, 5, *tp.shape[1:])
    mask = torch.ones(4, 5, dtype=torch.bool)
    idx = torch.tensor([0, 1, 2, 3])
    opt = torch.optim.Adam(m.parameters(), lr=3e-3)
    losses = []
    for _ in range(25):
        terms = m.elbo_terms(vp, tp, act, mask, mask, idx)
        loss = sum(terms.values())
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert np.mean(losses[-5:]) < 0.8 * np.mean(losses[:5]), losses


def _fake_alignment(D, separate):
    rng = np.random.default_rng(0)
    X = rng.normal(size=(120, D))
    Y = 1 / (1 + np.exp(-X[:, :6]))
    ranges = np.array([[0, 4], [0.12, 0.175], [0, 1], [3e3, 25e3], [0.3, 0.7], [0.1, 0.8]])
    return PropertyAlignment.fit(X, Y, ranges, separate=separate, units=("", "m", "", "Pa", "kg", ""))


def test_save_load_round_trip(tmp_path):
    m = _tiny("w-cm", seed=5)
    m.set_normalisation([0.0, 0.1], [1.0, 0.9], np.full(80, -1.0), np.full(80, 2.0))
    al = _fake_alignment(m.cfg.latent_dim, True)
    d = save_model(tmp_path / "mdl", m, al, model_id="test-model")
    lm = load_model(d)
    assert lm.model_id == "test-model" and lm.alignment is not None
    for k, v in m.state_dict().items():
        assert torch.equal(v, lm.model.state_dict()[k]), k
    vis, tac, act = _data(4, b=1, t=3)
    f1, f2 = CMLFFilter(m, al), CMLFFilter(lm)
    for t in range(3):
        o1 = f1.step(vis[0, t].numpy(), tac[0, t].numpy(), act[0, t].numpy())
        o2 = f2.step(vis[0, t].numpy(), tac[0, t].numpy(), act[0, t].numpy())
        np.testing.assert_allclose(o1.feature_mean, o2.feature_mean, atol=1e-6)
        np.testing.assert_allclose(o1.property_mean, o2.property_mean, atol=1e-6)
    assert o2.property_mean.shape == (6,) and (o2.property_std >= 0).all()
    # weights are plain tensors: loadable with weights_only=True
    sd = torch.load(d / "weights.pt", weights_only=True)
    assert isinstance(sd, dict)


def test_bad_files_give_clear_errors(tmp_path):
    m = _tiny("wo-cm")
    d = save_model(tmp_path / "m", m, _fake_alignment(m.cfg.latent_dim, True))
    with pytest.raises(ModelArtifactError, match="model directory not found"):
        load_model(tmp_path / "nope")
    # corrupt weights
    w = (d / "weights.pt").read_bytes()
    (d / "weights.pt").write_bytes(w[: len(w) // 2])
    with pytest.raises(ModelArtifactError, match="weights.pt"):
        load_model(d)
    (d / "weights.pt").write_bytes(w)
    # missing weights
    (d / "weights.pt").unlink()
    with pytest.raises(ModelArtifactError, match="weights not found.*weights.pt"):
        load_model(d)
    (d / "weights.pt").write_bytes(w)
    # config with the wrong shapes
    cfg = json.loads((d / "config.json").read_text())
    good = json.dumps(cfg)
    cfg["model"]["n_z"] = 7
    (d / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ModelArtifactError, match="weights.pt.*shape|do not match"):
        load_model(d)
    cfg = json.loads(good)
    cfg["inputs"]["tactile"]["shape"] = [80, 64]
    (d / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ModelArtifactError, match="inputs.tactile.shape"):
        load_model(d)
    cfg = json.loads(good)
    cfg["normalisation"]["tactile_min"] = [0.0] * 3
    (d / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ModelArtifactError, match="normalisation.tactile_min"):
        load_model(d)
    (d / "config.json").write_text("{not json")
    with pytest.raises(ModelArtifactError, match="config.json.*not valid JSON"):
        load_model(d)
    (d / "config.json").write_text(good)
    (d / "alignment.npz").write_bytes(b"garbage")
    with pytest.raises(ModelArtifactError, match="alignment.npz"):
        load_model(d)
    (d / "alignment.npz").unlink()
    assert load_model(d).alignment is None


def test_nan_and_shape_inputs_rejected():
    f = CMLFFilter(_tiny("w-cm"))
    vis = np.zeros((2, 128, 128), np.float32)
    tac = np.zeros((80, 80), np.float32)
    vis_nan = vis.copy()
    vis_nan[0, 5, 5] = np.nan
    with pytest.raises(ObservationError, match="visual_obs: contains 1 NaN/inf"):
        f.step(vis_nan, tac, np.zeros(3))
    # the step tests the pooled inputs: every kind of non-finite value must still get through
    # pooling, including +inf and -inf in one pooling cell (their mean is NaN)
    for where, bad in (("visual_obs", {(0, 0, 0): np.inf}), ("visual_obs", {(1, 127, 127): -np.inf}),
                       ("visual_obs", {(0, 4, 4): np.inf, (0, 4, 5): -np.inf}),
                       ("tactile_obs", {(0, 0): np.nan}),
                       ("tactile_obs", {(79, 79): np.inf, (79, 78): -np.inf, (3, 3): np.nan})):
        v, t = vis.copy(), tac.copy()
        for idx, val in bad.items():
            (v if where == "visual_obs" else t)[idx] = val
        with pytest.raises(ObservationError, match=f"{where}: contains {len(bad)} NaN/inf"):
            f.step(v, t, np.zeros(3))
    with pytest.raises(ObservationError, match="tactile_obs.*shape"):
        f.step(vis, np.zeros((80, 66)), np.zeros(3))
    with pytest.raises(ObservationError, match="action"):
        f.step(vis, tac, [0.0, np.inf, 0.0])
    assert f.k == 0  # rejected steps do not advance the filter
    # a read-only input (np.frombuffer of a message) is copied, not wrapped (torch would warn),
    # and a writable one is used as is but left unchanged
    ro = np.frombuffer(np.full((2, 128, 128), 0.5, np.float32).tobytes(), np.float32).reshape(2, 128, 128)
    tac_w = np.full((80, 80), 1.5, np.float32)
    f.step(ro, tac_w, np.zeros(3))
    assert f.k == 1 and (tac_w == 1.5).all()


def test_alignment_readout_matches_float64_kernel_ridge():
    """The read-out evaluates its kernel in float32 (cache footprint); with a small ridge the
    dual weights are large and of both signs, so check it against the float64 formula."""
    rng = np.random.default_rng(3)
    X = rng.normal(size=(1500, 32))
    Y = 0.5 + 0.3 * np.tanh(X[:, :6] * X[:, 6:12]) + 0.01 * rng.normal(size=(1500, 6))
    al = PropertyAlignment.fit(X, Y, np.tile([0.0, 1.0], (6, 1)), separate=False, reg=1e-3)
    m = al.models[0]
    assert np.abs(m.alpha).sum(0).max() > 100          # large weights: the case float32 sums fail
    Xq = X[rng.choice(1500, 200)] + 0.3 * rng.normal(size=(200, 32))
    xs = (Xq - m.x_mean) / m.x_std
    d2 = ((xs[:, None, :] - m.x_train[None]) ** 2).sum(-1)
    exact = np.exp(-m.gamma * d2) @ m.alpha + m.y_mean
    batch = al.predict_norm(Xq)
    # measured 2e-6; an all-float32 read-out (float32 weighted sum) is off by 1.5-2e-5 here
    assert np.abs(batch - exact).max() < 1e-5, np.abs(batch - exact).max()
    single = np.stack([al.predict_norm(x[None])[0] for x in Xq[:20]])    # the filter's per-step call
    assert np.abs(single - exact[:20]).max() < 1e-5
    # a latent far from every support point reads the training mean (no NaN, no subnormals)
    far = al.predict_norm(np.full((1, 32), 1e3))[0]
    assert np.allclose(far, m.y_mean, atol=1e-12)


def test_alignment_recovers_linear_map():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(300, 8))
    W = rng.normal(size=(8, 6)) * 0.1
    Y = 0.5 + X @ W
    ranges = np.tile([0.0, 1.0], (6, 1))
    al = PropertyAlignment.fit(X, Y, ranges, separate=False)
    Xt = rng.normal(size=(50, 8)) * 0.8
    truth = 0.5 + Xt @ W
    pred = al.predict_norm(Xt)
    rmse = np.sqrt(((pred - truth) ** 2).mean())
    r2 = 1 - ((pred - truth) ** 2).sum(0) / ((truth - truth.mean(0)) ** 2).sum(0)
    assert rmse < 0.02 and r2.min() > 0.95, (rmse, r2)
    # separate grouping: first half -> props 0..2, second half -> 3..5
    Y2 = np.concatenate([0.5 + X[:, :4] @ W[:4, :3], 0.5 + X[:, 4:] @ W[4:, 3:]], 1)
    al2 = PropertyAlignment.fit(X, Y2, ranges, separate=True)
    pred = al2.predict_norm(Xt)
    assert np.sqrt(((pred[:, :3] - (0.5 + Xt[:, :4] @ W[:4, :3])) ** 2).mean()) < 0.02


def test_unscented_std_shrinks_with_latent_variance():
    al = _fake_alignment(8, False)
    mu = np.zeros(8)
    stds = [al.predict_properties_norm(mu, np.full(8, v))[1] for v in (1.0, 0.1, 1e-3, 0.0)]
    for a, b in zip(stds, stds[1:]):
        assert (b <= a + 1e-12).all()
    assert stds[0].max() > 10 * stds[2].max()
    assert stds[-1].max() < 1e-6
    mean0, _ = al.predict_properties(mu, np.zeros(8))
    np.testing.assert_allclose(mean0, al.to_si(al.predict_norm(mu[None])[0]), rtol=1e-6)
    lo, hi = al.ranges[:, 0], al.ranges[:, 1]
    assert mean0.shape == (6,) and np.all(mean0 > lo - (hi - lo)) and np.all(mean0 < hi + (hi - lo))


def test_diagonal_sigma_points_equal_filterpy():
    from filterpy.kalman import MerweScaledSigmaPoints
    from cmlf_ros.core.model.alignment import diagonal_sigma_points
    rng = np.random.default_rng(3)
    for n in (3, 16):
        sp = MerweScaledSigmaPoints(n, alpha=1.0, beta=0.0, kappa=0.0)
        mu, var = rng.normal(size=n), rng.random(n) + 0.01
        np.testing.assert_allclose(diagonal_sigma_points(sp, mu, var), sp.sigma_points(mu, np.diag(var)), atol=1e-12)


def test_step_training_set_uses_every_step_or_the_last_n():
    from cmlf_ros.core.model.alignment import AlignmentError, step_training_set
    feats = np.arange(2 * 5 * 3, dtype=float).reshape(2, 5, 3)
    props = np.array([[0.1] * 6, [0.9] * 6])
    X, Y = step_training_set(feats, props)
    assert X.shape == (10, 3) and Y.shape == (10, 6)
    np.testing.assert_array_equal(Y[:5, 0], 0.1) and np.testing.assert_array_equal(Y[5:, 0], 0.9)
    X2, Y2 = step_training_set(feats, props, last_steps=2)
    np.testing.assert_array_equal(X2, feats[:, -2:].reshape(-1, 3))
    with pytest.raises(AlignmentError, match=r"expected \(N, T, D\)"):
        step_training_set(feats[0], props)


def test_ut_collapses_when_latent_variance_dwarfs_the_fit_support():
    """The failure the calibrated mode exists for: sigma points far outside the regressor's
    support give the training mean with ~0 std, whatever the latent mean says."""
    al = _fake_alignment(8, False)
    x = np.full(8, 1.5)                                       # an informative latent mean
    m_at, _ = al.predict_properties_norm(x, np.zeros(8))
    m_ut, s_ut = al.predict_properties_norm(x, np.full(8, 400.0))   # posterior std 20x the data's
    assert np.abs(m_at - al.models[0].y_mean).max() > 0.1
    np.testing.assert_allclose(m_ut, al.models[0].y_mean, atol=1e-3)
    assert s_ut.max() < 1e-3


def test_calibrated_uncertainty_uses_the_step_and_survives_save_load(tmp_path):
    from cmlf_ros.core.model.alignment import AlignmentError, residual_std_per_step
    al = _fake_alignment(8, False)
    rng = np.random.default_rng(3)
    truth = rng.uniform(size=(40, 6))
    err = np.linspace(0.3, 0.05, 20)[None, :, None]           # held-out error shrinking over 20 steps
    pred = truth[:, None, :] + err * rng.choice([-1.0, 1.0], size=(40, 20, 6))
    r = residual_std_per_step(pred, truth, smooth=1)
    np.testing.assert_allclose(r[:, 0], np.linspace(0.3, 0.05, 20), rtol=1e-9)
    al.set_calibration(r)
    assert al.uncertainty == "calibrated"
    x, v = np.full(8, 0.4), np.full(8, 400.0)
    m3, s3 = al.predict_properties_norm(x, v, step=3)
    np.testing.assert_allclose(m3, al.predict_norm(x[None])[0])     # the regressor at the mean, not the UT's
    np.testing.assert_allclose(s3, r[3])
    np.testing.assert_allclose(al.predict_properties_norm(x, v, step=500)[1], r[-1])  # past the horizon
    np.testing.assert_allclose(al.predict_properties_norm(x, v)[1], r[0])             # unknown step: widest
    _, s_si = al.predict_properties(x, v, step=3)
    np.testing.assert_allclose(s_si, r[3] * (al.ranges[:, 1] - al.ranges[:, 0]))
    al.save(tmp_path / "a.npz")
    back = PropertyAlignment.load(tmp_path / "a.npz")
    assert back.uncertainty == "calibrated"
    np.testing.assert_allclose(back.predict_properties_norm(x, v, step=7)[1], r[7])
    with pytest.raises(AlignmentError, match="finite positive"):
        al.set_calibration(np.zeros((5, 6)))


def test_choose_uncertainty_prefers_calibration_over_a_collapsed_ut():
    from cmlf_ros.training.alignment_fit import AlignmentFit, choose_uncertainty
    rng = np.random.default_rng(4)
    X = rng.normal(size=(400, 8))
    W = rng.normal(size=(8, 6)) * 0.15
    ranges = np.tile([0.0, 1.0], (6, 1))
    al = PropertyAlignment.fit(X, 0.5 + X @ W, ranges, separate=False)
    lat = rng.normal(size=(10, 1, 8)).repeat(12, 1)           # 10 validation episodes, 12 steps
    truth = 0.5 + lat[:, 0] @ W
    fit = AlignmentFit(al, "y", "all", 1e-2, 0.0)
    choose_uncertainty(fit, lat, np.full(lat.shape, 400.0), truth)
    assert fit.uncertainty == "calibrated" and fit.nll["calibrated"] < fit.nll["ut"]
    assert al.residual_std is not None and al.residual_std.shape == (12, 6)
