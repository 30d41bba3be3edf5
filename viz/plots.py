"""Report plots as PNG files (matplotlib, Agg backend): JSD heatmap, gesture Markov graph, ROC
curves, a trial timeline and the reaction-time histogram.

Every function takes plain arrays/dicts and an output path, writes one PNG there (creating the
folder) and returns the path. Nothing here computes a metric: the numbers come from
`monitors.evaluation.metrics` and `monitors.evaluation.analysis`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: never needs a display

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Patch, Rectangle  # noqa: E402

from monitors.context.markov import gesture_key  # noqa: E402

DPI = 120
RocEntry = tuple[np.ndarray, np.ndarray, float, str]  # (fpr, tpr, auc, trial name)


def _save(fig: plt.Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return path


def gesture_colors(gestures: Sequence[str]) -> dict[str, tuple]:
    """A fixed colour per gesture G1..G20 (same colour in every plot), grey for others."""
    cmap = plt.get_cmap("tab20")
    out = {}
    for g in gestures:
        n = gesture_key(g)[0]
        # G1..G10 on the dark tab20 shades, G11..G20 on the light ones
        out[g] = cmap((n - 1) % 10 * 2 + (n - 1) // 10 % 2) if n < 10**6 else (0.6,) * 3
    return out


# ---------------------------------------------------------------- JSD heatmap


def plot_jsd_heatmap(
    matrix: np.ndarray,
    names: Sequence[str],
    counts: Sequence[int],
    small_flags: Sequence[bool],
    path: str | Path,
    title: str = "Pairwise Jensen-Shannon divergence (bits) between class KDEs",
    segments: Sequence[int] | None = None,
) -> Path:
    """Heatmap of a symmetric JSD matrix in [0, 1]; labels carry n, small classes hatched.

    NaN cells (no KDE could be fitted) are grey; a small class's label is red with a "*" and
    its row and column are hatched. `segments` (per class), when given, joins n in the labels.
    """
    m = np.asarray(matrix, float)
    c = len(names)
    small = np.asarray(small_flags, bool)
    size = max(5.0, 0.45 * c + 3)
    fig, ax = plt.subplots(figsize=(size + 1.5, size))
    cmap = plt.get_cmap("viridis").with_extremes(bad="0.8")
    im = ax.imshow(np.ma.masked_invalid(m), cmap=cmap, vmin=0, vmax=1)
    fs = 7 if c > 12 else 9
    for i in range(c):
        for j in range(c):
            if np.isfinite(m[i, j]) and i != j:
                ax.text(
                    j,
                    i,
                    f"{m[i, j]:.2f}",
                    ha="center",
                    va="center",
                    fontsize=fs - 1,
                    color="white" if m[i, j] < 0.6 else "black",
                )
    for k in np.flatnonzero(small):
        for xy, w, h in (((k - 0.5, -0.5), 1, c), ((-0.5, k - 0.5), c, 1)):
            ax.add_patch(
                Rectangle(  # thin, light hatching keeps the cell values readable
                    xy,
                    w,
                    h,
                    fill=False,
                    hatch="//",
                    hatch_linewidth=0.6,
                    edgecolor=(1, 0, 0, 0.5),
                    lw=0,
                )
            )
    segs = [f", {k} seg" for k in segments] if segments is not None else [""] * c
    labels = [
        f"{n}{' *' if s else ''} (n={k}{g})"
        for n, k, s, g in zip(names, counts, small, segs, strict=True)
    ]
    ax.set_xticks(range(c), labels, rotation=60, ha="right", fontsize=fs)
    ax.set_yticks(range(c), labels, fontsize=fs)
    for tl in (*ax.get_xticklabels(), *ax.get_yticklabels()):
        if tl.get_text().split(" (n=")[0].endswith("*"):
            tl.set_color("red")
    fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04, label="JSD (bits)")
    ax.set_title(title, fontsize=10)
    if small.any():
        ax.set_xlabel(
            "* red, hatched: too few frames or segments for a meaningful estimate "
            "(kept, not hidden; grey = no KDE possible)",
            fontsize=8,
            color="red",
        )
    return _save(fig, path)


# ---------------------------------------------------------------- Markov graph


def _chain_dicts(transitions, initial, durations, names):
    if isinstance(transitions, Mapping):
        nodes = set(transitions) | {b for row in transitions.values() for b in row}
        nodes |= set(initial) | set(durations)
        names = sorted(nodes, key=gesture_key)
        trans = {a: dict(transitions.get(a, {})) for a in names}
        return names, trans, dict(initial), dict(durations)
    if names is None:
        raise ValueError("a transition matrix needs `names`")
    t = np.asarray(transitions, float)
    names = list(names)
    trans = {
        a: {b: t[i, j] for j, b in enumerate(names) if t[i, j] > 0 and i != j}
        for i, a in enumerate(names)
    }
    return (
        names,
        trans,
        dict(zip(names, np.asarray(initial, float), strict=True)),
        dict(zip(names, np.asarray(durations, float), strict=True)),
    )


ARC = 0.18  # arc3 curvature of the edges: a->b and b->a bend to opposite sides


def _bezier(a0: np.ndarray, b0: np.ndarray, rad: float, ts: np.ndarray) -> np.ndarray:
    """Points of matplotlib's arc3 curve from a0 to b0 (quadratic Bezier) at parameters ts."""
    d = b0 - a0
    ctrl = (a0 + b0) / 2 + rad * np.array([d[1], -d[0]])
    ts = ts[:, None]
    return (1 - ts) ** 2 * a0 + 2 * ts * (1 - ts) * ctrl + ts**2 * b0


def _edge(ax, pa: np.ndarray, pb: np.ndarray, p: float, r_node: float, centres: np.ndarray) -> None:
    """Curved arrow a->b from rim to rim that avoids other nodes, labelled with p."""
    others = centres[
        (np.linalg.norm(centres - pa, axis=1) > 1e-9)
        & (np.linalg.norm(centres - pb, axis=1) > 1e-9)
    ]
    ts = np.linspace(0.05, 0.95, 37)

    def clearance(rad: float) -> float:
        pts = _bezier(pa, pb, rad, ts)
        return (
            float(np.min(np.linalg.norm(pts[:, None] - others[None], axis=2)))
            if len(others)
            else np.inf
        )

    # the gentlest bend whose curve keeps clear of every other node (else the clearest one)
    rads = [ARC, -ARC, 0.3, -0.3, 0.45, -0.45, 0.6, -0.6]
    good = [r for r in rads if clearance(r) > 1.4 * r_node]
    rad = good[0] if good else max(rads, key=clearance)
    t0 = np.linspace(0, 0.5, 51)
    # rim crossings: first/last curve points outside the two end nodes
    near_a = np.linalg.norm(_bezier(pa, pb, rad, t0) - pa, axis=1)
    near_b = np.linalg.norm(_bezier(pa, pb, rad, 1 - t0) - pb, axis=1)
    ta = t0[np.argmax(near_a >= r_node)]
    tb = 1 - t0[np.argmax(near_b >= 1.05 * r_node)]
    a0, b0 = _bezier(pa, pb, rad, np.array([ta, tb]))
    # the trimmed curve is a quadratic Bezier again (blossom of the control points); arc3
    # takes its bend as rad relative to the new chord
    d = pb - pa
    ctrl = (pa + pb) / 2 + rad * np.array([d[1], -d[0]])
    c2 = (1 - ta) * (1 - tb) * pa + ((1 - ta) * tb + ta * (1 - tb)) * ctrl + ta * tb * pb
    d2 = b0 - a0
    rad = float(np.dot(c2 - (a0 + b0) / 2, [d2[1], -d2[0]]) / np.dot(d2, d2))
    ax.annotate(
        "",
        xy=b0,
        xytext=a0,
        arrowprops=dict(
            arrowstyle="-|>",
            mutation_scale=14,
            lw=0.5 + 3.0 * p,
            color="0.35",
            shrinkA=0,
            shrinkB=0,
            connectionstyle=f"arc3,rad={rad}",
            alpha=0.85,
        ),
    )
    pts = _bezier(a0, b0, rad, np.linspace(0.3, 0.7, 9))
    # the label goes where the arc is farthest from every node
    gap = np.min(np.linalg.norm(pts[:, None, :] - centres[None], axis=2), axis=1)
    mid = pts[int(np.argmax(gap))]
    ax.text(
        *mid,
        f"{p:.2f}",
        fontsize=8,
        ha="center",
        va="center",
        zorder=5,
        bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="0.7", lw=0.5, alpha=0.9),
    )


def _flow_order(names: list[str], trans: dict, init: dict) -> list[str]:
    """Greedy task order: the likeliest start, then the likeliest unvisited successor."""
    left = list(names)
    out: list[str] = []
    cur = max(left, key=lambda g: init.get(g, 0.0))
    while left:
        out.append(cur)
        left.remove(cur)
        nxt = [b for b in sorted(trans.get(cur, {}), key=lambda b: -trans[cur][b]) if b in left]
        if nxt:
            cur = nxt[0]
        elif left:  # dead end: the unvisited gesture most likely entered from the path so far
            cur = max(left, key=lambda b: max(trans.get(a, {}).get(b, 0.0) for a in out))
    return out


def plot_markov_graph(
    transitions: Mapping[str, Mapping[str, float]] | np.ndarray,
    initial: Mapping[str, float] | np.ndarray,
    durations: Mapping[str, float] | np.ndarray,
    path: str | Path,
    names: Sequence[str] | None = None,
    cutoff: float = 0.05,
    title: str = "Gesture Markov chain (segment transitions)",
    order: str = "flow",
) -> Path:
    """Gestures on a circle; arrows for transitions with p >= cutoff, labelled with p.

    `order`: "flow" puts the nodes around the circle in task order (the most likely first
    gesture, then each most likely unvisited successor, so the main path runs round the rim
    and few arrows cross the middle); "number" in G-number order.

    Dicts: transitions {from: {to: p}}, initial {g: p}, durations {g: mean s}; or arrays with
    `names`. Node text gives the mean duration; the initial probability is an arrow from
    "start". Arrow width grows with p.
    """
    names, trans, init, dur = _chain_dicts(transitions, initial, durations, names)
    if order == "flow":
        names = _flow_order(names, trans, init)
    c = len(names)
    ang = np.pi / 2 - 2 * np.pi * np.arange(c) / max(c, 1)
    pos = {g: np.array([np.cos(a), np.sin(a)]) for g, a in zip(names, ang, strict=True)}
    colors = gesture_colors(names)
    centres = np.array([pos[g] for g in names])
    fig, ax = plt.subplots(figsize=(9, 9.5))
    r_node = 0.12
    for a in names:
        for b, p in trans[a].items():
            if p >= cutoff and a != b:
                _edge(ax, pos[a], pos[b], p, r_node, centres)
    for g in names:
        x, y = pos[g]
        ax.add_patch(plt.Circle((x, y), r_node, color=colors[g], ec="black", zorder=3))
        d = dur.get(g, np.nan)
        ax.text(
            x,
            y,
            f"{g}\n{d:.1f} s" if np.isfinite(d) else g,
            ha="center",
            va="center",
            fontsize=9,
            zorder=4,
            weight="bold",
        )
        p0 = init.get(g, 0.0)
        if p0 >= cutoff:
            out = pos[g] * 1.45
            ax.annotate(
                "",
                xy=pos[g] * (1 + r_node * 1.1),
                xytext=out,
                arrowprops=dict(arrowstyle="-|>", lw=0.5 + 3.5 * p0, color="tab:green"),
            )
            ax.text(
                *(pos[g] * 1.55),
                f"start\n{p0:.2f}",
                ha="center",
                va="center",
                fontsize=8,
                color="tab:green",
            )
    ax.set_xlim(-1.4, 1.4)
    ax.set_ylim(-1.3, 1.75)
    ax.set_aspect("equal")
    ax.axis("off")
    ax.set_title(f"{title}\nnode: mean duration; edges with p >= {cutoff:g}", fontsize=11)
    return _save(fig, path)


# ---------------------------------------------------------------- ROC curves


def plot_roc_curves(
    curves_by_setup: Mapping[str, Mapping[str, RocEntry]], path: str | Path
) -> Path:
    """One panel per setup with its best, median and worst trial's ROC curve (AUC in legend)."""
    setups = list(curves_by_setup)
    n = max(len(setups), 1)
    cols = min(n, 3)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.2 * rows), squeeze=False)
    styles = {"best": ("tab:green", "-"), "median": ("tab:blue", "--"), "worst": ("tab:red", ":")}
    for ax, setup in zip(axes.flat, setups, strict=False):
        for key, (color, ls) in styles.items():
            entry = curves_by_setup[setup].get(key)
            if entry is None:
                continue
            fpr, tpr, auc, trial = entry
            ax.plot(fpr, tpr, color=color, ls=ls, lw=1.8, label=f"{key}: {trial} (AUC {auc:.2f})")
        ax.plot([0, 1], [0, 1], color="0.6", lw=0.8)
        ax.set(
            xlim=(0, 1),
            ylim=(0, 1.01),
            xlabel="false positive rate",
            ylabel="true positive rate",
            title=setup,
            aspect="equal",
        )
        ax.legend(loc="lower right", fontsize=7)
        ax.grid(alpha=0.3)
    for ax in axes.flat[len(setups) :]:
        ax.axis("off")
    fig.suptitle("ROC curves per setup (best, median and worst trial by AUC)")
    fig.tight_layout()
    return _save(fig, path)


# ---------------------------------------------------------------- timeline


def _spans(mask: np.ndarray) -> list[tuple[int, int]]:
    m = np.asarray(mask, bool).astype(np.int8)
    d = np.diff(np.concatenate([[0], m, [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True))


def _bands(ax, t: np.ndarray, labels: np.ndarray, y: float, colors: dict) -> None:
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    labels = np.asarray(labels).astype(str)
    cuts = np.flatnonzero(labels[1:] != labels[:-1]) + 1
    for s, e in zip(np.concatenate([[0], cuts]), np.concatenate([cuts, [len(t)]]), strict=True):
        g = labels[s]
        if g == "":
            continue
        t1 = t[e] if e < len(t) else t[-1] + dt
        ax.broken_barh([(t[s], t1 - t[s])], (y - 0.4, 0.8), color=colors[g], ec="none")


def plot_timeline(
    t: np.ndarray,
    true_gesture: np.ndarray,
    est_gesture: np.ndarray,
    p_unsafe: np.ndarray,
    alarm: np.ndarray,
    error_onsets: Sequence[float] | np.ndarray,
    path: str | Path,
    title: str = "",
    erroneous: np.ndarray | None = None,
    threshold: float | None = None,
) -> Path:
    """Gesture bands (truth, estimate), p_unsafe, alarm spans shaded, error onsets as lines.

    `erroneous` (per-frame truth), when given, is drawn as a bar under the gesture bands;
    `threshold` as a dashed line on the p_unsafe axis.
    """
    t = np.asarray(t, float)
    true_gesture, est_gesture = (
        np.asarray(true_gesture).astype(str),
        np.asarray(est_gesture).astype(str),
    )
    names = sorted({g for g in (*true_gesture, *est_gesture) if g}, key=gesture_key)
    colors = gesture_colors(names)
    fig, (ax0, ax1) = plt.subplots(
        2, 1, figsize=(12, 4.8), sharex=True, gridspec_kw={"height_ratios": [1, 1.6]}
    )
    _bands(ax0, t, true_gesture, 2.0, colors)
    _bands(ax0, t, est_gesture, 1.0, colors)
    ticks, tick_labels = [1.0, 2.0], ["estimated", "true"]
    if erroneous is not None:
        for s, e in _spans(erroneous):
            t1 = t[e] if e < len(t) else t[-1]
            ax0.broken_barh([(t[s], t1 - t[s])], (-0.3, 0.6), color="tab:red")
        ticks, tick_labels = [0.0, *ticks], ["erroneous", *tick_labels]
    ax0.set_yticks(ticks, tick_labels)
    ax0.set_ylim(min(ticks) - 0.6, 2.6)
    ax0.legend(
        handles=[Patch(color=colors[g], label=g) for g in names],
        ncol=min(len(names), 8),
        loc="lower left",
        bbox_to_anchor=(0, 1.0),
        fontsize=8,
        frameon=False,
    )
    ax1.plot(t, np.asarray(p_unsafe, float), color="black", lw=1.0, label="p_unsafe")
    for s, e in _spans(alarm):
        ax1.axvspan(t[s], t[min(e, len(t) - 1)], color="tab:orange", alpha=0.3, lw=0)
    onsets = np.asarray(error_onsets, float)
    for k, x in enumerate(onsets[np.isfinite(onsets)]):
        for ax in (ax0, ax1):
            ax.axvline(
                x,
                color="tab:red",
                lw=1.2,
                ls="--",
                label="error onset" if k == 0 and ax is ax1 else None,
            )
    if threshold is not None:
        ax1.axhline(threshold, color="0.4", ls=":", lw=1, label=f"threshold {threshold:g}")
    handles, _ = ax1.get_legend_handles_labels()
    handles.append(Patch(color="tab:orange", alpha=0.3, label="alarm"))
    ax1.legend(handles=handles, loc="upper right", fontsize=8)
    ax1.set(ylim=(-0.02, 1.02), ylabel="p_unsafe", xlabel="time (s)", xlim=(t[0], t[-1]))
    ax1.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


# ---------------------------------------------------------------- reaction times


def plot_reaction_histogram(
    reaction_ms_by_setup: Mapping[str, Sequence[float] | np.ndarray],
    path: str | Path,
    bins: int = 30,
) -> Path:
    """Overlaid histograms of reaction times (ms, positive = early) per setup; NaN = missed.

    The legend gives per setup the detected count, the missed count and the median.
    """
    fig, ax = plt.subplots(figsize=(8, 4.5))
    data = {k: np.asarray(v, float) for k, v in reaction_ms_by_setup.items()}
    found = np.concatenate([v[np.isfinite(v)] for v in data.values()] + [np.array([])])
    edges = np.histogram_bin_edges(found if len(found) else np.array([-1.0, 1.0]), bins=bins)
    cmap = plt.get_cmap("tab10")
    for k, (setup, v) in enumerate(data.items()):
        ok = v[np.isfinite(v)]
        med = f", median {np.median(ok):.0f} ms" if len(ok) else ""
        ax.hist(
            ok,
            bins=edges,
            histtype="step",
            lw=1.8,
            color=cmap(k % 10),
            label=f"{setup}: {len(ok)} detected, {len(v) - len(ok)} missed{med}",
        )
    ax.axvline(0, color="black", lw=1)
    ax.set_ylim(0, ax.get_ylim()[1] * 1.15)  # headroom for the early/late captions
    ax.text(0.01, 0.97, "← late (after the error)", transform=ax.transAxes, va="top", fontsize=8)
    ax.text(
        0.99,
        0.97,
        "early (before the error) →",
        transform=ax.transAxes,
        va="top",
        ha="right",
        fontsize=8,
    )
    ax.set(
        xlabel="reaction time = error time - first alarm (ms)",
        ylabel="erroneous gestures",
        title="Reaction time per setup",
    )
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(0, -0.15))
    ax.grid(alpha=0.3)
    return _save(fig, path)


__all__ = [
    "gesture_colors",
    "plot_jsd_heatmap",
    "plot_markov_graph",
    "plot_reaction_histogram",
    "plot_roc_curves",
    "plot_timeline",
]
