"""The analyses behind the method's design, as pure functions on arrays (numpy/scipy, no plots).

1. Distribution analysis (Yasar & Alemzadeh, DSN 2020, figure of pairwise divergences): the
   frames are split into erroneous-gesture classes — (gesture, normal/erroneous) pairs such as
   "G2 normal", "G2 erroneous" — and for each class a Gaussian-kernel density of its kinematics
   is estimated; the pairwise Jensen-Shannon divergence between the class densities says how
   far apart the classes are (base 2, so 0 = same distribution, 1 = disjoint supports).

   Representation (the choice, and why): the features are standardised (z-scores over all
   classified frames pooled) and projected on their first `dims` principal components (3 by
   default), and ONE joint `scipy.stats.gaussian_kde` (Scott's bandwidth) is fitted per class
   in that space. A joint KDE on all 38 JIGSAWS variables is not tractable (bandwidth and sample
   needs grow exponentially with the dimension), and per-feature 1-D KDEs would ignore how the
   variables co-vary, so a low-dimensional joint density is the compromise; the share of
   variance the components keep is returned with the result so that a reader can judge it.
   A class with more than `max_fit` frames is fitted on a random subset of them (the cost of
   a KDE evaluation is linear in its points). Frames at 30 Hz are strongly correlated, so
   Scott's rule (which assumes independent samples) gives a somewhat narrow bandwidth.

   JSD estimator: Monte Carlo over the mixture. With a = log p(x), b = log q(x) and
   log m = logaddexp(a, b) - ln 2, JSD = 1/2 E_p[a - log m] + 1/2 E_q[b - log m]; each
   expectation is a mean over `n_mc` draws from that class's KDE. The formula is symmetric in
   the two classes, a class against itself gives exactly 0 and the estimate is clipped to
   [0, 1] (Monte Carlo noise can push it a hair outside).

   Small classes: a class is flagged `small` when it has fewer than `min_samples` frames
   (default 50, 1.7 s of JIGSAWS), fewer than `min_segments` separate segments (default 5:
   the frames of one segment are one demonstration, strongly correlated, so a class seen in
   a handful of segments describes those demonstrations more than the class) or fewer than
   dims + 2 distinct points. Small classes stay in the matrix — their divergences are computed
   when a KDE can be fitted at all (NaN otherwise) — and are marked by the flag, never hidden.

2. The task's gesture Markov chain from transcriptions (`gesture_chain`): segment-to-segment
   transition probabilities (no self-transitions), the distribution of first gestures and the
   mean gesture durations, from raw counts (no smoothing, unlike the monitor's `MarkovPrior`,
   which needs smoothing to filter but would blur a picture of the data). Segments follow
   `monitors.context.markov.segments`: "" frames split nothing, so a gap between two runs of one
   gesture
   joins them — the same convention the prior learns with.

3. `representative_trials`: the best, median and worst trial by per-trial ROC AUC, with their
   ROC curves (`monitors.evaluation.metrics`), for the report's ROC plot.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.stats import gaussian_kde

from monitors.context.markov import segment_counts
from monitors.evaluation.metrics import roc_auc, roc_curve
from monitors.evaluation.metrics import segments as runs
from twin.types import gesture_key

LN2 = float(np.log(2.0))


# ---------------------------------------------------------------- classes


def class_labels(
    gesture: np.ndarray, erroneous: np.ndarray, labelled: np.ndarray | None = None
) -> np.ndarray:
    """Per-frame class name "<gesture> normal|erroneous"; "" where unlabelled or not classed.

    `labelled` (e.g. `JigsawsTrial.error_labelled`) marks frames that have an error label: a
    frame without one is neither normal nor erroneous and gets "".
    """
    g = np.asarray(gesture).astype(str)
    err = np.asarray(erroneous, bool)
    ok = g != ""
    if labelled is not None:
        ok &= np.asarray(labelled, bool)
    kind = np.where(err, " erroneous", " normal")
    return np.where(ok, np.char.add(g, kind), "")


def class_key(name: str) -> tuple[tuple[int, str], int]:
    """Sort key: by gesture number, normal before erroneous."""
    g, _, kind = name.partition(" ")
    return gesture_key(g), int(kind == "erroneous")


def class_samples(
    features: Sequence[np.ndarray],
    classes: Sequence[np.ndarray],
) -> tuple[dict[str, np.ndarray], dict[str, int]]:
    """Frames per class pooled over trials, and the number of separate segments per class.

    `features[i]` is trial i's [N_i, F] array, `classes[i]` its per-frame class names ("" =
    left out). Returns ({class: [n, F]}, {class: segment count}), classes in `class_key` order.
    """
    if len(features) != len(classes):
        raise ValueError(f"{len(features)} feature arrays but {len(classes)} label arrays")
    rows: dict[str, list[np.ndarray]] = {}
    segs: dict[str, int] = {}
    for i, (x, c) in enumerate(zip(features, classes, strict=True)):
        x, c = np.asarray(x, float), np.asarray(c).astype(str)
        if x.ndim != 2 or len(x) != len(c):
            raise ValueError(f"trial {i}: features {x.shape} do not match {len(c)} labels")
        for name, s, e in runs(c, ignore=("",)):
            rows.setdefault(name, []).append(x[s:e])
            segs[name] = segs.get(name, 0) + 1
    order = sorted(rows, key=class_key)
    return {k: np.concatenate(rows[k]) for k in order}, {k: segs[k] for k in order}


# ---------------------------------------------------------------- projection


@dataclass(frozen=True)
class Projection:
    """Standardise-then-PCA map fitted on pooled frames: z = ((x - mean) / scale) @ components.T"""

    mean: np.ndarray  # [F]
    scale: np.ndarray  # [F]
    components: np.ndarray  # [dims, F], orthonormal rows
    explained: np.ndarray  # [dims] share of the standardised variance each component keeps

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return ((np.asarray(x, float) - self.mean) / self.scale) @ self.components.T


def fit_projection(x: np.ndarray, dims: int) -> Projection:
    """Principal components of the z-scored features (constant features get scale 1)."""
    x = np.asarray(x, float)
    if x.ndim != 2 or len(x) < 2:
        raise ValueError(f"need an [N >= 2, F] array to fit a projection, got {x.shape}")
    if not 1 <= dims <= x.shape[1]:
        raise ValueError(f"dims must be in 1..{x.shape[1]}, got {dims}")
    mean, scale = x.mean(axis=0), x.std(axis=0)
    scale = np.where(scale > 0, scale, 1.0)
    z = (x - mean) / scale
    _, sv, vt = np.linalg.svd(z, full_matrices=False)
    var = sv**2
    return Projection(mean, scale, vt[:dims], var[:dims] / var.sum())


# ---------------------------------------------------------------- divergences


@dataclass(frozen=True)
class DivergenceResult:
    """Pairwise JSD (base 2) between class densities; small classes flagged, not dropped."""

    matrix: np.ndarray  # [C, C], symmetric, zero diagonal, NaN where a KDE could not be fitted
    names: list[str]
    counts: np.ndarray  # [C] frames per class
    segments: np.ndarray  # [C] separate segments per class
    small: np.ndarray  # [C] bool: too small for a meaningful estimate
    explained: np.ndarray  # share of variance kept by the projection ([] when none was used)

    def pair(self, a: str, b: str) -> float:
        """JSD between two named classes."""
        return float(self.matrix[self.names.index(a), self.names.index(b)])


def _fit_kde(x: np.ndarray, max_fit: int, rng: np.random.Generator) -> gaussian_kde | None:
    if len(x) > max_fit:
        x = x[rng.choice(len(x), max_fit, replace=False)]
    try:
        return gaussian_kde(x.T)
    except (np.linalg.LinAlgError, ValueError):  # too few or degenerate points
        return None


def kde_logpdf(kde: gaussian_kde, points: np.ndarray, block: int = 256) -> np.ndarray:
    """`kde.logpdf(points)` ([d, m] -> [m]) as whitened dot products and a log-sum-exp, in
    place, `block` points at a time: the same numbers to ~1e-13, faster than scipy's loop
    (the report's divergence matrix of 17 x 17 KDEs of <= 3,000 points on 2,000 draws, on
    Needle_Passing: 10.8 s instead of 43.4 s)."""
    chol = np.linalg.cholesky(kde.covariance)
    zx = np.linalg.solve(chol, kde.dataset)  # [d, n] whitened data
    zy = np.linalg.solve(chol, np.atleast_2d(points))  # [d, m]
    log_w = np.log(kde.weights) - 0.5 * (zx * zx).sum(axis=0)  # [n]
    log_norm = -0.5 * kde.d * np.log(2 * np.pi) - np.log(np.diag(chol)).sum()
    out = np.empty(zy.shape[1])
    buf = np.empty((block, zx.shape[1]))
    for a in range(0, zy.shape[1], block):
        y = zy[:, a : a + block]
        e = buf[: y.shape[1]]
        np.dot(y.T, zx, out=e)  # log kernel terms, less the |y|^2 / 2 added back below
        e += log_w
        top = e.max(axis=1)
        e -= top[:, None]
        np.exp(e, out=e)
        out[a : a + y.shape[1]] = top - 0.5 * (y * y).sum(axis=0) + np.log(e.sum(axis=1))
    return out + log_norm


def _jsd(l_pp: np.ndarray, l_pq: np.ndarray, l_qq: np.ndarray, l_qp: np.ndarray) -> float:
    """JSD in bits from log densities on draws from p (l_pp, l_pq) and from q (l_qq, l_qp)."""
    kl_pm = np.mean(l_pp - np.logaddexp(l_pp, l_pq)) + LN2
    kl_qm = np.mean(l_qq - np.logaddexp(l_qq, l_qp)) + LN2
    return float(np.clip(0.5 * (kl_pm + kl_qm) / LN2, 0.0, 1.0))


def jsd_matrix(
    samples: Mapping[str, np.ndarray],
    rng: np.random.Generator,
    *,
    segments: Mapping[str, int] | None = None,
    n_mc: int = 2000,
    max_fit: int = 3000,
    min_samples: int = 50,
    min_segments: int = 5,
) -> DivergenceResult:
    """Pairwise JSD between Gaussian KDEs of each class's samples ({class: [n, d]}).

    `segments` gives the number of separate segments per class (None: not checked).
    """
    names = list(samples)
    xs = [np.atleast_2d(np.asarray(samples[k], float)) for k in names]
    dims = {x.shape[1] for x in xs}
    if len(dims) > 1:
        raise ValueError(f"classes have different feature widths {sorted(dims)}")
    d = dims.pop() if dims else 0
    counts = np.array([len(x) for x in xs], int)
    nseg = np.array([segments[k] if segments else min_segments for k in names], int)
    distinct = np.array([len(np.unique(x, axis=0)) for x in xs], int)
    small = (counts < min_samples) | (nseg < min_segments) | (distinct < d + 2)
    kdes = [_fit_kde(x, max_fit, rng) if n > d else None for x, n in zip(xs, distinct, strict=True)]
    draws = [k.resample(n_mc, seed=rng) if k is not None else None for k in kdes]
    c = len(names)
    # logp[i, j] = log density of class j on the draws from class i
    logp: list[list[np.ndarray | None]] = [[None] * c for _ in range(c)]
    for i in range(c):
        for j in range(c):
            if draws[i] is not None and kdes[j] is not None:
                logp[i][j] = kde_logpdf(kdes[j], draws[i])
    m = np.full((c, c), np.nan)
    for i in range(c):
        for j in range(i, c):
            if logp[i][j] is not None:
                m[i, j] = m[j, i] = _jsd(logp[i][i], logp[i][j], logp[j][j], logp[j][i])
    np.fill_diagonal(m, np.where(np.isnan(np.diag(m)), np.nan, 0.0))
    return DivergenceResult(m, names, counts, nseg, small, np.array([]))


def distribution_analysis(
    features: Sequence[np.ndarray],
    gestures: Sequence[np.ndarray],
    erroneous: Sequence[np.ndarray],
    rng: np.random.Generator,
    *,
    labelled: Sequence[np.ndarray] | None = None,
    dims: int = 3,
    **kw,
) -> DivergenceResult:
    """The whole DSN 2020 analysis from per-trial features [N_i, F] and per-frame labels.

    Classes as `class_labels`, projection as `fit_projection` (on all classified frames),
    divergences as `jsd_matrix` (keyword options pass through).
    """
    lab = labelled if labelled is not None else [None] * len(features)
    classes = [class_labels(g, e, m) for g, e, m in zip(gestures, erroneous, lab, strict=True)]
    samples, nseg = class_samples(features, classes)
    if not samples:
        raise ValueError("no classified frames (no gesture with an error label)")
    proj = fit_projection(np.concatenate(list(samples.values())), dims)
    res = jsd_matrix({k: proj(v) for k, v in samples.items()}, rng, segments=nseg, **kw)
    return DivergenceResult(
        res.matrix, res.names, res.counts, res.segments, res.small, proj.explained
    )


# ---------------------------------------------------------------- Markov chain


@dataclass(frozen=True)
class GestureChain:
    """The task's gesture Markov chain, estimated from transcriptions by counting segments.

    `transitions[i, j]` = P(next gesture j | gesture i), i != j; a row with no outgoing
    segment (a gesture that only ever ends a trial) is all zero. `initial` = share of trials
    starting with each gesture. Durations are means over segments, in seconds.
    """

    gestures: list[str]
    transitions: np.ndarray  # [C, C] rows sum to 1 (or 0), zero diagonal
    counts: np.ndarray  # [C, C] transition counts
    initial: np.ndarray  # [C]
    mean_duration_s: np.ndarray  # [C]
    n_segments: np.ndarray  # [C]

    def as_dicts(self) -> tuple[dict[str, dict[str, float]], dict[str, float], dict[str, float]]:
        """(transitions {from: {to: p}} with p > 0, initial {g: p}, durations {g: s})."""
        g = self.gestures
        trans = {
            a: {b: float(self.transitions[i, j]) for j, b in enumerate(g) if self.transitions[i, j]}
            for i, a in enumerate(g)
        }
        return (
            trans,
            {a: float(p) for a, p in zip(g, self.initial, strict=True)},
            {a: float(s) for a, s in zip(g, self.mean_duration_s, strict=True)},
        )


def gesture_chain(label_sequences: Sequence[Sequence[str]], rate_hz: float) -> GestureChain:
    """Count segment transitions, first gestures and durations over per-trial label sequences."""
    sc = segment_counts([[str(x) for x in s] for s in label_sequences], None)
    names = [str(g) for g in sc.classes]
    counts, first, frames = sc.transitions, sc.first, sc.frames
    nseg = np.array([len(ls) for ls in sc.lengths], int)
    out = counts.sum(axis=1, keepdims=True)
    trans = np.divide(counts, out, out=np.zeros_like(counts), where=out > 0)
    return GestureChain(names, trans, counts, first / first.sum(), frames / nseg / rate_hz, nseg)


# ---------------------------------------------------------------- ROC trials

RocEntry = tuple[np.ndarray, np.ndarray, float, str]  # (fpr, tpr, auc, trial name)


def representative_trials(
    per_trial: Sequence[tuple[np.ndarray, np.ndarray]], names: Sequence[str] | None = None
) -> dict[str, RocEntry]:
    """{"best", "median", "worst"}: (fpr, tpr, auc, name) of trials picked by per-trial AUC.

    Trials whose AUC is undefined (only one class present) are skipped; the median is the
    lower middle trial of the AUC order. Empty dict when no trial has both classes.
    """
    names = list(names) if names is not None else [f"trial {i}" for i in range(len(per_trial))]
    if len(names) != len(per_trial):
        raise ValueError(f"{len(per_trial)} trials but {len(names)} names")
    aucs = np.array([roc_auc(y, s) for y, s in per_trial])
    ok = np.flatnonzero(np.isfinite(aucs))
    if len(ok) == 0:
        return {}
    order = ok[np.argsort(aucs[ok], kind="stable")]
    picks = {"best": order[-1], "median": order[(len(order) - 1) // 2], "worst": order[0]}
    out: dict[str, RocEntry] = {}
    for key, i in picks.items():
        fpr, tpr, _ = roc_curve(*per_trial[i])
        out[key] = (fpr, tpr, float(aucs[i]), names[i])
    return out


__all__ = [
    "DivergenceResult",
    "GestureChain",
    "Projection",
    "class_labels",
    "class_samples",
    "distribution_analysis",
    "fit_projection",
    "gesture_chain",
    "jsd_matrix",
    "representative_trials",
]
