"""monitors.evaluation.analysis (JSD of class KDEs, gesture chain, ROC trial picks) and viz.plots
PNGs."""

import matplotlib.image as mpimg
import numpy as np
import pytest
from scipy.integrate import quad
from scipy.stats import norm

from monitors.evaluation import analysis as an
from viz import plots


def rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


# ---------------------------------------------------------------- JSD


def test_kde_logpdf_equals_scipys_near_and_far():
    from scipy.stats import gaussian_kde

    g = rng(9)
    x = g.normal(0, 1, (3, 700)) * np.array([[1.0], [0.1], [5.0]])
    for kde in (gaussian_kde(x), gaussian_kde(x, weights=g.uniform(0.1, 1.0, 700))):
        near = kde.resample(300, seed=g)
        far = near + np.array([[40.0], [0.0], [0.0]])  # ~40 bandwidths away: tiny densities
        for pts in (near, far):
            assert np.allclose(an.kde_logpdf(kde, pts, block=128), kde.logpdf(pts), atol=1e-9)


def test_jsd_same_distribution_near_zero_and_disjoint_near_one():
    g = rng(1)
    samples = {
        "G1 normal": g.normal(0, 1, (1500, 2)),
        "G1 erroneous": g.normal(0, 1, (1500, 2)),  # same law, other draws
        "G2 normal": g.normal(30, 1, (1500, 2)),  # 30 sd away: no overlap
    }
    r = an.jsd_matrix(samples, rng(2), n_mc=1000)
    assert r.pair("G1 normal", "G1 erroneous") < 0.05
    assert r.pair("G1 normal", "G2 normal") > 0.99
    assert r.pair("G1 erroneous", "G2 normal") > 0.99
    np.testing.assert_array_equal(r.matrix, r.matrix.T)
    np.testing.assert_array_equal(np.diag(r.matrix), 0.0)
    assert np.all((r.matrix >= 0) & (r.matrix <= 1))
    assert r.counts.tolist() == [1500, 1500, 1500]
    assert not r.small.any()


def test_jsd_matches_numeric_jsd_of_two_gaussians():
    # 1-D N(0,1) vs N(1.5,1): JSD from quadrature on the true densities, in bits
    def integrand(x):
        p, q = norm.pdf(x), norm.pdf(x, 1.5)
        m = (p + q) / 2
        return 0.5 * (p * np.log2(p / m) + q * np.log2(q / m))

    truth = quad(integrand, -12, 14)[0]
    g = rng(3)
    s = {"a": g.normal(0, 1, (3000, 1)), "b": g.normal(1.5, 1, (3000, 1))}
    est = an.jsd_matrix(s, rng(4), n_mc=4000, max_fit=3000).pair("a", "b")
    assert 0.30 < truth < 0.34  # about 0.32 bits
    assert est == pytest.approx(truth, abs=0.03)


def test_small_classes_flagged_not_hidden():
    g = rng(5)
    samples = {
        "G1 normal": g.normal(0, 1, (400, 2)),
        "G1 erroneous": g.normal(0, 1, (30, 2)),  # < 50 frames
        "G2 normal": g.normal(0, 1, (400, 2)),  # enough frames but from one segment
        "G2 erroneous": np.ones((80, 2)),  # one distinct point: no KDE possible
    }
    segs = {"G1 normal": 5, "G1 erroneous": 4, "G2 normal": 1, "G2 erroneous": 6}
    r = an.jsd_matrix(samples, rng(6), segments=segs, n_mc=500)
    assert r.names == list(samples)
    assert r.small.tolist() == [False, True, True, True]
    assert np.isfinite(r.pair("G1 normal", "G1 erroneous"))  # small but still estimated
    assert np.isnan(r.matrix[3]).all() and np.isnan(r.matrix[:, 3]).all()
    assert r.counts.tolist() == [400, 30, 400, 80]
    assert r.segments.tolist() == [5, 4, 1, 6]


def test_class_labels_leave_out_unlabelled_frames():
    c = an.class_labels(
        np.array(["G1", "G1", "", "G2", "G2"]),
        np.array([0, 0, 0, 1, 1], bool),
        labelled=np.array([1, 1, 1, 1, 0], bool),
    )
    assert c.tolist() == ["G1 normal", "G1 normal", "", "G2 erroneous", ""]


def test_distribution_analysis_on_synthetic_trials():
    g = rng(7)
    feats, gest, err = [], [], []
    for _ in range(4):
        # 100 frames of G1 normal, 100 of G1 erroneous (shifted 8 sd in feature 0), 100 of G2
        x = g.normal(0, 1, (300, 5))
        x[100:200, 0] += 8.0
        x[200:, 1] += 8.0
        feats.append(x)
        gest.append(np.array(["G1"] * 200 + ["G2"] * 100))
        err.append(np.r_[np.zeros(100, bool), np.ones(100, bool), np.zeros(100, bool)])
    r = an.distribution_analysis(feats, gest, err, rng(8), dims=2, n_mc=800)
    assert r.names == ["G1 normal", "G1 erroneous", "G2 normal"]
    assert r.counts.tolist() == [400, 400, 400]
    assert r.segments.tolist() == [4, 4, 4]
    assert r.pair("G1 normal", "G1 erroneous") > 0.9
    assert len(r.explained) == 2 and 0 < r.explained.sum() <= 1


def test_projection_keeps_the_dominant_direction():
    g = rng(9)
    x = np.c_[g.normal(0, 1, 500), g.normal(0, 1, 500), g.normal(0, 1, 500)]
    x[:, 1] = x[:, 0] * 100 + g.normal(0, 1, 500)  # feature 1 copies feature 0 (other scale)
    p = an.fit_projection(x, 1)
    assert p.explained[0] == pytest.approx(2 / 3, abs=0.05)  # two of three z-scored units
    assert abs(p.components[0, 2]) < 0.1
    assert p(x).shape == (500, 1)


# ---------------------------------------------------------------- gesture chain


def test_gesture_chain_hand_computed():
    # trial 1 segments: G1(3) G2(2) G3(1) G2(2); trial 2: G1(2) "" G1(1) G3(4) (gap joins G1)
    t1 = ["G1"] * 3 + ["G2"] * 2 + ["G3"] + ["G2"] * 2
    t2 = ["G1"] * 2 + [""] + ["G1"] + ["G3"] * 4
    ch = an.gesture_chain([t1, t2], rate_hz=2.0)
    assert ch.gestures == ["G1", "G2", "G3"]
    # G1 -> G2 once, G1 -> G3 once; G2 -> G3 once; G3 -> G2 once
    np.testing.assert_allclose(ch.transitions, [[0, 0.5, 0.5], [0, 0, 1], [0, 1, 0]])
    np.testing.assert_array_equal(ch.counts, [[0, 1, 1], [0, 0, 1], [0, 1, 0]])
    np.testing.assert_allclose(ch.initial, [1, 0, 0])
    # mean frames: G1 (3+3)/2 = 3, G2 (2+2)/2 = 2, G3 (1+4)/2 = 2.5; at 2 Hz
    np.testing.assert_allclose(ch.mean_duration_s, [1.5, 1.0, 1.25])
    assert ch.n_segments.tolist() == [2, 2, 2]
    trans, init, dur = ch.as_dicts()
    assert trans == {"G1": {"G2": 0.5, "G3": 0.5}, "G2": {"G3": 1.0}, "G3": {"G2": 1.0}}
    assert init["G1"] == 1.0 and dur["G3"] == 1.25


def test_gesture_chain_terminal_gesture_row_is_zero():
    ch = an.gesture_chain([["G10"] * 2 + ["G2"] * 3], rate_hz=1.0)
    assert ch.gestures == ["G2", "G10"]  # G-number order
    np.testing.assert_array_equal(ch.transitions, [[0, 0], [1, 0]])
    np.testing.assert_allclose(ch.initial, [0, 1])


# ---------------------------------------------------------------- ROC trial picks


def test_representative_trials_by_auc():
    y = np.array([0, 0, 1, 1], bool)
    per_trial = [
        (y, np.array([0.1, 0.2, 0.8, 0.9])),  # AUC 1
        (y, np.array([0.9, 0.8, 0.2, 0.1])),  # AUC 0
        (y, np.array([0.1, 0.8, 0.2, 0.9])),  # AUC 0.75
        (np.zeros(4, bool), np.arange(4.0)),  # one class only: skipped
    ]
    r = an.representative_trials(per_trial, ["a", "b", "c", "d"])
    assert {k: (v[3], v[2]) for k, v in r.items()} == {
        "best": ("a", 1.0),
        "median": ("c", 0.75),
        "worst": ("b", 0.0),
    }
    fpr, tpr, _, _ = r["best"]
    assert fpr[0] == 0 and tpr[-1] == 1
    assert an.representative_trials(per_trial[3:]) == {}


# ---------------------------------------------------------------- plots


def assert_png(path):
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 200
    rgb = img[..., :3].reshape(-1, 3)
    # not blank: many distinct colours, not one flat background
    assert len(np.unique(np.round(rgb, 2), axis=0)) > 20
    assert rgb.std() > 0.05


def test_plot_jsd_heatmap(tmp_path):
    m = np.array([[0, 0.3, np.nan], [0.3, 0, np.nan], [np.nan, np.nan, np.nan]])
    p = plots.plot_jsd_heatmap(
        m,
        ["G1 normal", "G1 erroneous", "G2 normal"],
        [500, 40, 3],
        [False, True, True],
        tmp_path / "sub" / "jsd.png",
    )
    assert p == tmp_path / "sub" / "jsd.png"
    assert_png(p)


def test_plot_markov_graph_dicts_and_arrays(tmp_path):
    ch = an.gesture_chain(
        [["G1"] * 3 + ["G2"] * 2 + ["G3"] + ["G2"] * 2, ["G1"] * 2 + ["G3"] * 4], 30.0
    )
    assert_png(plots.plot_markov_graph(*ch.as_dicts(), tmp_path / "m1.png"))
    p = plots.plot_markov_graph(
        ch.transitions, ch.initial, ch.mean_duration_s, tmp_path / "m2.png", names=ch.gestures
    )
    assert_png(p)
    with pytest.raises(ValueError, match="names"):
        plots.plot_markov_graph(ch.transitions, ch.initial, ch.mean_duration_s, tmp_path / "x")


def test_plot_roc_curves(tmp_path):
    g = rng(10)
    per_trial = []
    for k in range(5):
        y = g.random(200) < 0.3
        per_trial.append((y, y * k * 0.3 + g.random(200)))
    picks = an.representative_trials(per_trial)
    p = plots.plot_roc_curves({"hybrid": picks, "baseline": picks}, tmp_path / "roc.png")
    assert_png(p)


def test_plot_timeline(tmp_path):
    t = np.arange(300) / 30
    true = np.array(["G1"] * 100 + ["G2"] * 120 + [""] * 20 + ["G3"] * 60)
    est = np.array(["G1"] * 110 + ["G2"] * 110 + ["G3"] * 80)
    p_unsafe = np.clip(np.sin(t) ** 2, 0, 1)
    alarm = p_unsafe > 0.8
    err = np.zeros(300, bool)
    err[100:220] = True
    p = plots.plot_timeline(
        t,
        true,
        est,
        p_unsafe,
        alarm,
        [4.0],
        tmp_path / "tl.png",
        title="trial X",
        erroneous=err,
        threshold=0.8,
    )
    assert_png(p)


def test_plot_reaction_histogram(tmp_path):
    g = rng(11)
    r = {"hybrid": np.r_[g.normal(200, 300, 40), np.nan], "baseline": g.normal(-900, 400, 40)}
    assert_png(plots.plot_reaction_histogram(r, tmp_path / "rt.png"))
