"""The published belief's core: touch physics accumulation, the learned read-out and the gated,
accumulating fusion (core/belief), on synthetic windows whose physics is known."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from cmlf_ros.core.belief import EVIDENCE_NAMES, EpisodeEvidence, EvidenceReadout, PublishedBelief
from cmlf_ros.core.belief.evidence import index
from cmlf_ros.core.belief.touch_evidence import G, TouchEvidence
from cmlf_ros.core.phases import GRASP, LIFT, PALPATION, ROTATE

sys.path.insert(0, str(Path(__file__).parent / "helpers"))
from belief_rows import mass_rows
from touch_windows import window as touch_window

rng = np.random.default_rng(0)
Y_PILLARS = np.r_[24:33, 33:42]          # the vertical shear channels of both pads' pillars


def window(normal_n: float = 0.0, vertical_load_n: float = 0.0, bias: float = 0.01) -> np.ndarray:
    """A window with a constant sensor bias (touch_windows.window)."""
    return touch_window(normal_n, vertical_load_n, offset=bias, rng=rng)


def run_protocol(mass_kg: float, missing: set[int] = frozenset(),
                 shear_gain: np.ndarray | None = None) -> tuple[TouchEvidence, list[np.ndarray]]:
    """A scripted episode: 6 palpation windows without contact, 6 grasp windows closing 3 mm per
    step with the force rising, then LIFT / ROTATE windows holding the mass; `shear_gain` (18,)
    scales each pillar's vertical shear channel (a rig's per-pillar gain error)."""
    te = TouchEvidence()
    gain = np.ones(80)
    if shear_gain is not None:
        gain[Y_PILLARS] = shear_gain
    feats = []
    k = 0
    for _ in range(6):
        te.add(None if k in missing else window(), np.array([0.09, 0, 0]), PALPATION)
        feats.append(te.features())
        k += 1
    for j in range(6):
        te.add(None if k in missing else window(normal_n=0.8 * j), np.array([0.07 - 0.003 * j, 0, 0]), GRASP)
        feats.append(te.features())
        k += 1
    for j in range(20):
        load = mass_kg * G if j >= 2 else 0.0
        te.add(None if k in missing else window(4.0, load) * gain, np.array([0.055, 0.01 if j >= 1 else 0.0, 0]),
               LIFT if j < 10 else ROTATE)
        feats.append(te.features())
        k += 1
    return te, feats


def test_held_load_reads_the_mass_and_removes_the_sensor_bias():
    te, feats = run_protocol(0.43)
    f = dict(zip(EVIDENCE_NAMES, feats[-1]))
    assert f["held_load_kg"] == pytest.approx(0.43, abs=2e-3)
    # the windows before the load arrived are not counted as held
    assert f["n_held"] == 18
    assert f["levels_reached"] >= 3          # the loading curve crossed 0.5, 1 and 2 N


def test_pillar_quantiles_of_the_ratio_barely_follow_one_pillar_whose_gain_runs_high():
    """Every pillar carries the same shear-to-normal ratio. A rig whose pillar shear gains spread
    by 10 % (one at +25 %) moves the maximum over pillars by that pillar's gain; the median over
    the pillars of each one's peak moves by the median gain."""
    _, base = run_protocol(0.43)
    gain = np.exp(np.random.default_rng(5).normal(0.0, 0.1, 18))
    gain[7] = 1.25
    _, shifted = run_protocol(0.43, shear_gain=gain)
    f0, f1 = dict(zip(EVIDENCE_NAMES, base[-1])), dict(zip(EVIDENCE_NAMES, shifted[-1]))
    assert f0["pillar_ratio_p50"] == pytest.approx(f0["ratio_max"], rel=0.05)   # one ratio everywhere
    assert f1["ratio_max"] / f0["ratio_max"] == pytest.approx(1.25, abs=0.03)
    assert f1["pillar_ratio_p50"] / f0["pillar_ratio_p50"] == pytest.approx(np.median(gain), abs=0.02)
    assert abs(np.median(gain) - 1.0) < 0.08


def test_missing_windows_leave_the_evidence_where_it_was():
    te, feats = run_protocol(0.6, missing={20, 21, 22})
    assert np.array_equal(feats[19], feats[22])
    assert not np.array_equal(feats[22], feats[23])
    te.reset()
    assert te.counts == (0, 0)
    assert te.features()[index("held_load_kg")] == 0.0


def _synthetic_rows(n_ep: int = 60, T: int = 30):
    return mass_rows(rng, n_ep, T)


def test_readout_learns_the_mass_and_its_std_never_grows_with_evidence(tmp_path):
    E, Y, ep = _synthetic_rows(n_ep=61)
    fit = ep < 60                    # the last episode is held out of the fit
    ro = EvidenceReadout.fit(E[fit], Y[fit], ep[fit])
    for sig in ro.sigma["mass"]:     # one table per quartile of the predicted mass
        assert np.isinf(sig[0])
        assert np.all(np.diff(sig[1:]) <= 0)
        # about 0.03 kg with one held window, about 0.03 / sqrt(19) with nineteen
        assert 0.02 < sig[1] < 0.06 and sig[-1] < 0.014
    last = len(E) - 1                # the held-out episode's final step, nineteen held windows
    mean, std, count = ro.predict(E[last])
    assert count[4] == 19
    assert mean[4] == pytest.approx(Y[last, 4], abs=0.03)
    assert mean[0] == 2 and std[0] < 0.2
    ro.save(tmp_path / "belief.npz")
    back = EvidenceReadout.load(tmp_path / "belief.npz")
    assert np.array_equal(back.predict(E[last])[0], mean)
    # the filter's per-step path equals the batch path used for fitting and evaluation
    rows_mean, rows_std = ro.predict_rows(E[::7])
    for i, r in enumerate(range(0, len(E), 7)):
        m, s, _ = ro.predict(E[r])
        np.testing.assert_allclose(m, rows_mean[i], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(s, rows_std[i], rtol=1e-12)


def test_a_longer_grasp_than_any_in_training_keeps_its_measurement():
    """Heavy objects were held for at most 5 windows in training, light ones for 19. A heavy
    object held for 12 (a longer protocol phase) still gets the 5-window std, not none."""
    E, Y, ep = _synthetic_rows(n_ep=120)     # 30 episodes per quartile of the mass: a table each
    heavy = Y[:, 4] > 0.6
    E[heavy, index("n_held")] = np.minimum(E[heavy, index("n_held")], 5)
    ro = EvidenceReadout.fit(E, Y, ep)
    e = E[np.flatnonzero(heavy)[-1]].copy()
    e[index("n_held")] = 12
    mean, std, count = ro.predict(e)
    e[index("n_held")] = 5
    assert count[4] == 12 and np.isfinite(std[4])
    assert std[4] == pytest.approx(ro.predict(e)[1][4])


def test_episodes_whose_evidence_stops_growing_do_not_set_the_std_of_the_others():
    """Two badly read episodes whose hold ends after 3 windows repeat that reading for their 16
    remaining steps. At 3 held windows they are 2 of 62 episodes, not 32 of 92 rows: the mass
    std there stays that of the other 60 (0.03 / sqrt(3) kg)."""
    E, Y, ep = _synthetic_rows(n_ep=62, T=30)
    stuck = ep >= 60
    E[stuck, index("n_held")] = np.minimum(E[stuck, index("n_held")], 3)
    E[stuck, index("held_load_kg")] = Y[stuck, 4] + np.where(ep[stuck] == 60, 0.15, -0.15)
    ro = EvidenceReadout.fit(E, Y, ep)
    clean = EvidenceReadout.fit(E[~stuck], Y[~stuck], ep[~stuck])
    sig, ref = ro.sigma["mass"][:, 3], clean.sigma["mass"][:, 3]
    assert np.all(ref < 0.03)
    np.testing.assert_allclose(sig, ref, rtol=0.25)     # counted per row: 0.15 in one quartile


def test_std_bins_do_not_split_a_cluster_of_predictions():
    """Catalogue textures read at five levels: a value-bin edge at a quantile ran through the
    0.39 cluster and gave its low readings the std of black objects. The edges fall between
    clusters; a smooth distribution keeps its quantiles."""
    from cmlf_ros.core.belief.readout_fit import value_edges
    gen = np.random.default_rng(3)
    levels = np.array([0.0, 0.39, 0.59, 0.78, 1.0])
    pred = np.concatenate([lv + gen.normal(0.0, 0.005 if lv == 0 else 0.03, 300) for lv in levels])
    edges = value_edges(pred)
    assert len(edges) == 3
    # every edge between two levels, more than 2.5 of their spreads from either
    assert np.abs(edges[:, None] - levels[None, :]).min() > 0.075, edges
    assert np.quantile(pred, 0.25) == pytest.approx(0.39, abs=0.05)  # where the quantile edge was
    smooth = gen.lognormal(0.0, 1.0, 2000)
    np.testing.assert_allclose(value_edges(smooth), np.quantile(smooth, [0.25, 0.5, 0.75]))


def test_readout_file_errors_name_the_file_and_field(tmp_path):
    bad = tmp_path / "belief.npz"
    np.savez(bad, format=np.array("cmlf-belief-readout/6"))
    with pytest.raises(ValueError, match="belief.npz: field 'size__weights' missing"):
        EvidenceReadout.load(bad)
    np.savez(bad, format=np.array("cmlf-belief-readout/5"))
    with pytest.raises(ValueError, match="'format' is 'cmlf-belief-readout/5', expected 'cmlf-belief-readout/6' "
                                         r"\(refit it with python -m cmlf_ros.training.fit_belief\)"):
        EvidenceReadout.load(bad)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="junk.npz: not a readable .npz"):
        EvidenceReadout.load(tmp_path / "junk.npz")


def test_fusion_accumulates_and_the_prior_yields_to_contradicting_touch():
    E, Y, ep = _synthetic_rows()
    ro = EvidenceReadout.fit(E, Y, ep)
    truth = 0.62
    prior_mean = np.array([2, 0.15, 0.5, 1e4, 0.3, 0.3])     # the look says 0.3 kg
    prior_std = np.array([0.5, 0.01, 0.1, 5e3, 0.02, 0.2])   # and is sure of it
    fb = PublishedBelief(ro, gate="chi2")
    stds, means, weights = [], [], []
    for t in range(30):
        e = np.zeros(len(EVIDENCE_NAMES))
        n = max(0, t - 10)
        e[index("n_held")] = n
        e[index("held_load_kg")] = truth
        e[index("sq_a3")], e[index("sq_shape_class")] = 0.075, 2
        b = fb.step(prior_mean, prior_std, e, visual_observed=True)
        stds.append(b.std[4])
        means.append(b.mean[4])
        weights.append(b.prior_weight[4])
    # before touch: the prior; once touch measures 0.62 kg the 0.3 kg prior is rejected
    assert means[5] == pytest.approx(0.3) and weights[5] == 1.0
    assert means[-1] == pytest.approx(truth, abs=0.01) and weights[-1] == 0.0
    assert np.all(np.diff(stds[12:]) <= 1e-12)
    # an agreeing prior is multiplied in: the belief is tighter than the measurement alone
    b_agree = PublishedBelief(ro).step(np.r_[prior_mean[:4], truth, 0.3], prior_std, e, True)
    assert 0 < b_agree.prior_weight[4] < 1 and b_agree.std[4] < ro.predict(e)[1][4]


def test_silent_steps_move_nothing():
    E, Y, ep = _synthetic_rows()
    fb = PublishedBelief(EvidenceReadout.fit(E, Y, ep))
    e = E[25].copy()
    b1 = fb.step(np.array([2, 0.15, 0.5, 1e4, 0.5, 0.3]), np.full(6, 0.1), e, visual_observed=True)
    # vision silent, touch unchanged: a drifting read-out must not move the belief
    b2 = fb.step(np.array([1, 0.12, 0.9, 2e4, 0.3, 0.6]), np.full(6, 0.05), e, visual_observed=False)
    assert np.array_equal(b1.mean, b2.mean) and np.array_equal(b1.std, b2.std)


def test_episode_evidence_keeps_the_superquadric_across_resets():
    ev = EpisodeEvidence()
    ev.set_superquadric(np.array([0.035, 0.035, 0.06, 0.1, 1.0, 0.001, 0]))
    ev.reset()
    out = ev.step(None, None, np.zeros(3), 0)
    assert out[index("sq_a3")] == 0.06
    ev.set_superquadric(None)
    assert np.isnan(ev.step(None, None, np.zeros(3), 0)[index("sq_a3")])


def test_prior_std_floor_is_the_non_increasing_envelope_of_the_calibrated_std():
    from types import SimpleNamespace

    from cmlf_ros.core.belief import prior_std_floor
    table = np.array([[0.3] * 6, [0.1] * 6, [0.2] * 6, [0.05] * 6])      # normalised, noisy per step
    al = SimpleNamespace(residual_std=table, ranges=np.array([[0, 4], [0.12, 0.175], [0, 1], [3e3, 25e3],
                                                             [0.3, 0.7], [0.1, 0.8]]))
    floor = prior_std_floor(al)
    np.testing.assert_allclose(floor[:, 4], [0.3 * 0.4, 0.2 * 0.4, 0.2 * 0.4, 0.05 * 0.4])
    assert np.all(np.diff(floor, axis=0) <= 0)
    assert prior_std_floor(SimpleNamespace(residual_std=None)) is None


def test_a_frozen_prior_is_not_needed_and_the_belief_is_the_same_without_it():
    E, Y, ep = _synthetic_rows()
    ro = EvidenceReadout.fit(E, Y, ep)
    a, b = PublishedBelief(ro), PublishedBelief(ro)
    rows = E[:30].copy()
    rows[:, index("n_frames")] = 5
    rows[:, index("n_grasp")] = 3        # stiffness, texture and mass evidence from step 11 on
    rows[:11, index("n_grasp")] = 0
    rng_prior = np.random.default_rng(1)
    for t in range(30):
        pm, ps = rng_prior.uniform(0.2, 0.8, 6), rng_prior.uniform(0.05, 0.1, 6)
        need = b.needs_prior
        ra = a.step(pm, ps, rows[t], True)
        rb = b.step(pm if need else None, ps if need else None, rows[t], True)
        np.testing.assert_array_equal(ra.mean, rb.mean)
        np.testing.assert_array_equal(ra.std, rb.std)
    assert not b.needs_prior      # every property had evidence by the end
    with pytest.raises(ValueError, match="the prior is needed"):
        PublishedBelief(ro).step(None, None, rows[0], True)
