"""readings.py's figures: Fig. 3(a) under each re-labelling of the committed literal runs, and
the stiffer materials against the literal scene on the reduced set."""
from __future__ import annotations

import math

import numpy as np

from experiments.readings_features import READINGS, Reading, in_paper_range, steady
from granjax.constants import GRAVITY as G  # (cm/s^2)
from granjax.constants import PAPER_BOX as L_BOX  # (cm)


# --- Fig. 3 under each re-labelling ---------------------------------------------------------

FIG3_READINGS = ("literal", "velocity_axis", "time_base", "peak_to_peak")


def marker_of(frequency, k):
    """The paper's symbol of a frequency label (granjax.plot.FREQUENCY_MARKERS), another one else."""
    from granjax.plot import FREQUENCY_MARKERS, OTHER_MARKERS

    for f, m in FREQUENCY_MARKERS.items():
        if math.isclose(frequency, f, rel_tol=1e-6):
            return m
    return OTHER_MARKERS[k % len(OTHER_MARKERS)]


def fig3_panel(ax, reading: Reading, cols, fit):
    """One reading's Fig. 3(a): b over A omega on the paper's axis, log-log, the steady points
    inside the paper's frequency range (those the fit sees) by frequency label, open = fast and
    filled = slow cooling; the paper's law (eqs. 6 + 7, C_g = 0.1, C_l = 0.45) solid, granjax's
    fit under this reading dashed."""
    import matplotlib
    from granjax.fit import PAPER_C_G, PAPER_C_L, combined_law

    p = reading.to_paper(cols)
    sel = steady(p) & in_paper_range(p)
    labels = sorted(set(np.round(p["frequency"][sel], 9).tolist()))
    cmap = matplotlib.colormaps["viridis"]
    for k, f in enumerate(labels):
        colour = cmap(k / max(len(labels) - 1, 1) * 0.9)
        at_f = sel & np.isclose(p["frequency"], f)
        for protocol, fill in (("fast", "none"), ("slow", colour)):
            s = at_f & (p["protocol"] == protocol)
            if s.any():
                ax.plot(p["velocity"][s], p["damping"][s], ls="none", marker=marker_of(f, k), ms=4,
                        color=colour, mfc=fill, label=f"{f:.3g} Hz, {protocol}")
    v = np.geomspace(*(np.array([p["velocity"][sel].min(), p["velocity"][sel].max()]) if sel.any()
                       else np.array([10.0, 2000.0])), 200)
    ax.plot(v, combined_law(v, PAPER_C_G, PAPER_C_L, L_BOX, G), "k-", lw=1.5,
            label=f"paper: $C_g$ = {PAPER_C_G:g}, $C_l$ = {PAPER_C_L:g}")
    title = reading.name
    if fit is not None:
        ax.plot(v, combined_law(v, fit["C_g"], fit["C_l"], L_BOX, G), color="C3", ls="--", lw=1.5,
                label=f"granjax fit: $C_g$ = {fit['C_g']:.3g}, $C_l$ = {fit['C_l']:.3g}")
        paper_min = math.sqrt(PAPER_C_L * G * L_BOX / PAPER_C_G)
        title += f" (min at {fit['minimum_velocity']:.3g} cm/s; paper {paper_min:.3g})"
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_title(title, fontsize=9)
    ax.set_xlabel(r"$A\omega$ on the paper's axis (cm/s)")
    ax.set_ylabel("b (1/s)")


def draw_fig3(out, fig3_cols, path):
    """Fig. 3(a) in each re-labelling of the committed literal runs (:data:`FIG3_READINGS`), one
    panel each, the same axes throughout, to ``path`` (PNG, written atomically)."""
    from granjax import plot

    fig = plot.new_figure(11.0, 8.5)
    axes = fig.subplots(2, 2, sharex=True, sharey=True).ravel()
    by_name = {r.name: r for r in READINGS}
    for ax, name in zip(axes, FIG3_READINGS):
        fit = out["readings"].get(name, {}).get("fit")
        fig3_panel(ax, by_name[name], fig3_cols, fit)
        plot.add_legend(ax, fontsize=6, ncol=3, loc="upper right")
    b = fig3_cols["damping"][steady(fig3_cols)]
    if b.size:  # the points' range: the laws' steep ends leave the panel rather than squeeze the points
        axes[0].set_ylim(b.min() / 2, b.max() * 8)  # room above for the legends
    for ax in axes:
        ax.label_outer()
    fig.suptitle("Fig. 3(a) under each reading: the paper's law (solid) over the literal model's points", fontsize=10)
    return plot.save_figure(fig, path)


STIFF_PANELS = ("literal_reduced", "stiff_10", "stiff_10_gamma_kept", "stiff_100")


def draw_stiff(out, data, path):
    """Fig. 3(a) of the new runs, one panel per scene (:data:`STIFF_PANELS`): the literal scene
    and the stiffer materials on the same reduced set, the paper's law (solid) and the scene's
    own fit (dashed) over the points."""
    from granjax import plot

    fig = plot.new_figure(11.0, 8.5)
    axes = fig.subplots(2, 2, sharex=True, sharey=True).ravel()
    by_name = {r.name: r for r in READINGS}
    for ax, name in zip(axes, STIFF_PANELS):
        reading = by_name[name]
        cols = data.get(reading.data, (None,))[0]
        if cols is None:
            ax.set_title(f"{name}: no data", fontsize=9)
            continue
        fig3_panel(ax, reading, cols, out["readings"].get(name, {}).get("fit"))
        plot.add_legend(ax, fontsize=6, ncol=2, loc="upper right")
    for ax in axes:
        ax.label_outer()
    fig.suptitle("The stiffer materials against the literal scene (10 + 10 cycles, 20 and 40 Hz): the paper's law "
                 "(solid), each scene's fit (dashed)", fontsize=10)
    return plot.save_figure(fig, path)
