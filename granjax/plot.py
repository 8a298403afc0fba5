"""Figures of the paper (matplotlib, imported lazily; drawn on the Agg canvas, never pyplot).

Every function draws one figure, saves it as PNG to ``path`` and returns the
:class:`matplotlib.figure.Figure`. Figures are built on ``FigureCanvasAgg`` directly, so they
do not touch the interactive backend of a notebook or a GUI.

Point lists are what the experiment scripts record: dicts (or a table of columns) with
``frequency`` (Hz), ``velocity`` (A omega, cm/s), ``gamma``, ``damping`` (b, 1/s),
``max_collective_velocity`` (V, cm/s), ``protocol`` ("fast" or "slow") and ``status``
("ok" or "failed"; failed points are not drawn).
"""
from __future__ import annotations

import math
import os

import numpy as np

from .constants import GRAVITY, PAPER_BOX

# The paper's symbols per frequency (Figs. 2 and 3): <| 2.5, <> 5, [] 10, o 20, |> 40, /\ 80 Hz.
FREQUENCY_MARKERS = {2.5: "<", 5.0: "D", 10.0: "s", 20.0: "o", 40.0: ">", 80.0: "^"}
OTHER_MARKERS = "vphP*X8"


def new_figure(width=6.0, height=4.5):
    """A matplotlib Figure on the Agg canvas (no display, no pyplot state).

    Args:
      width, height: its size, inches.

    Returns:
      the Figure.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height))
    FigureCanvasAgg(fig)
    return fig


def save_figure(fig, path):
    """Save as PNG under a temporary name and rename (:func:`granjax.files.atomic_binary`): an
    existing figure is replaced only by a whole new one.

    Args:
      fig, path: the figure; the PNG's path (its folder is made).

    Returns:
      the figure.
    """
    from .files import atomic_binary

    folder = os.path.dirname(os.path.abspath(os.fspath(path)))
    os.makedirs(folder, exist_ok=True)
    atomic_binary(path, lambda fh: fig.savefig(fh, format="png", dpi=120, bbox_inches="tight"))
    return fig


def add_legend(ax, **kwargs):
    """A legend on ``ax`` where something drawn has a label.

    Args:
      ax, kwargs: the axes; matplotlib's legend options.

    Returns:
      None.
    """
    if ax.get_legend_handles_labels()[0]:  # nothing drawn (every point failed): no legend
        ax.legend(**kwargs)


def _saved_against_drive(fig, ax, path, ylabel: str, fontsize: int):
    """The figure, log-log against the drive's velocity amplitude, with its legend, saved."""
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(r"$A\omega$ (cm/s)")
    ax.set_ylabel(ylabel)
    add_legend(ax, fontsize=fontsize)
    return save_figure(fig, path)


def _marker(frequency, seen):
    for f, m in FREQUENCY_MARKERS.items():
        if math.isclose(frequency, f, rel_tol=1e-6):
            return m
    return OTHER_MARKERS[seen % len(OTHER_MARKERS)]


def _columns(points, ok_only=True):
    """A list of point dicts or a dict of columns -> dict of numpy columns, ok points only
    unless ``ok_only`` is false."""
    if isinstance(points, dict):
        cols = {k: np.asarray(v) for k, v in points.items()}
    else:
        points = list(points)
        keys = set().union(*(p.keys() for p in points)) if points else set()
        cols = {k: np.asarray([p.get(k, np.nan) for p in points]) for k in keys}
    if ok_only and "status" in cols:
        ok = np.asarray([str(s) == "ok" for s in cols["status"]])
        cols = {k: v[ok] for k, v in cols.items()}
    return cols


def _by_frequency(cols):
    """(frequency, marker, colour, index array) per distinct frequency, ascending."""
    import matplotlib

    freqs = np.asarray(cols.get("frequency", []), np.float64)
    distinct = sorted(set(np.round(freqs, 9).tolist()))
    cmap = matplotlib.colormaps["viridis"]
    out = []
    for k, f in enumerate(distinct):
        colour = cmap(k / max(len(distinct) - 1, 1) * 0.9)
        out.append((f, _marker(f, k), colour, np.flatnonzero(np.isclose(freqs, f))))
    return out


def velocity_field(field: dict, path, *, title=None, ax=None):
    """Quiver plot of a cycle-averaged velocity field (Fig. 1), container frame.

    Arrows share one scale: the longest, V, spans 1.5 cells.

    Args:
      field: the dict of :func:`granjax.observables.velocity_field` (``vx``, ``vy`` in cm/s on a
        cells x cells grid, row index y; ``x``, ``y`` cell centres in cm; ``max_collective_velocity``).
      path: the PNG's path.
      title: the panel's title (None: V in cm/s).
      ax: axes to draw on; then nothing is saved (``path`` may be None).

    Returns:
      the Figure.
    """
    fig = None
    if ax is None:
        fig = new_figure(5.0, 5.0)
        ax = fig.add_subplot()
    vx, vy = np.asarray(field["vx"], np.float64), np.asarray(field["vy"], np.float64)
    x, y = np.asarray(field["x"], np.float64), np.asarray(field["y"], np.float64)
    X, Y = np.meshgrid(x, y)
    V = float(field.get("max_collective_velocity", np.nanmax(np.hypot(vx, vy))))
    cell = float(x[1] - x[0]) if len(x) > 1 else 1.0
    scale = V / (1.5 * cell) if np.isfinite(V) and V > 0 else 1.0
    ok = np.isfinite(vx) & np.isfinite(vy)
    if ok.any():
        ax.quiver(X[ok], Y[ok], vx[ok], vy[ok], angles="xy", scale_units="xy", scale=scale, width=0.004)
    side = float(x[-1] + x[0]) if len(x) else 1.0  # cell centres are symmetric in [0, L]
    ax.set_xlim(0, side)
    ax.set_ylim(0, side)
    ax.set_aspect("equal")
    ax.set_xlabel("x (cm)")
    ax.set_ylabel("y (cm)")
    ax.set_title(title if title is not None else f"V = {V:.3g} cm/s")
    if fig is not None:
        save_figure(fig, path)
    return fig if fig is not None else ax.figure


def velocity_fields(fields, titles, path, *, columns=None):
    """Panels of velocity fields side by side (Fig. 1 (a)-(e)); ``fields[k]`` may be None
    (a failed point: the panel says so).

    Args:
      fields, titles: :func:`velocity_field`'s fields (or None) and the panels' titles.
      path: the PNG's path.
      columns: panels a row (None: up to 5).

    Returns:
      the Figure.
    """
    n = len(fields)
    if n == 0:
        raise ValueError("velocity_fields needs at least one field")
    columns = columns or min(n, 5)
    rows = math.ceil(n / columns)
    fig = new_figure(3.2 * columns, 3.4 * rows)
    for k, (field, title) in enumerate(zip(fields, titles)):
        ax = fig.add_subplot(rows, columns, k + 1)
        if field is None:
            ax.text(0.5, 0.5, "failed", ha="center", va="center", transform=ax.transAxes)
            ax.set_title(title)
            ax.set_xticks([])
            ax.set_yticks([])
            continue
        velocity_field(field, None, title=title, ax=ax)
    return save_figure(fig, path)


def collective_velocity(points, path, *, critical=None, max_mismatch=0.1):
    """V (longest cycle-averaged arrow) over A omega per frequency, log-log (Fig. 2).
    Points whose two dissipation estimates differ by more than ``max_mismatch`` (the bed not yet
    steady) are drawn pale, joined by a dotted line.

    Args:
      points, path: the sweep's points (dicts, or a dict of columns); the PNG's path.
      critical: the onset A omega (cm/s), when given drawn as a dotted vertical line.
      max_mismatch: the relative mismatch above which a point is not steady.

    Returns:
      the Figure.
    """
    cols = _columns(points)
    fig = new_figure()
    ax = fig.add_subplot()
    any_unsteady = False
    for f, marker, colour, idx in _by_frequency(cols):
        order = idx[np.argsort(cols["velocity"][idx].astype(float))]
        v, V = cols["velocity"][order].astype(float), cols["max_collective_velocity"][order].astype(float)
        steady = np.ones(len(order), bool)
        if "power_mismatch" in cols:
            steady = ~(cols["power_mismatch"][order].astype(float) > max_mismatch)
        ax.plot(v, V, color=colour, ls=":", lw=0.8)
        ax.plot(np.where(steady, v, np.nan), V, marker=marker, color=colour, mfc="none", ls="-", lw=0.8,
                label=f"{f:g} Hz")
        if not steady.all():
            any_unsteady = True
            ax.plot(v[~steady], V[~steady], marker=marker, color=colour, mfc="none", ls="none", alpha=0.35)
    if any_unsteady:
        ax.plot([], [], color="0.6", ls=":", marker="o", mfc="none", alpha=0.6,
                label=f"not steady (mismatch > {max_mismatch:.0%})")
    if critical is not None and np.isfinite(critical):
        ax.axvline(critical, color="k", ls=":", lw=1, label=f"onset {critical:.3g} cm/s")
    return _saved_against_drive(fig, ax, path, "V (cm/s)", fontsize=8)


def damping(points, path, *, x="velocity", fit=None, L=PAPER_BOX, g=GRAVITY):
    """b over A omega (``x="velocity"``, Fig. 3a) or over Gamma (``x="gamma"``, Fig. 3b),
    log-log, one symbol per frequency: open = fast cooling, filled = slow cooling.

    Args:
      points, path: the sweep's points (dicts, or a dict of columns); the PNG's path.
      x: "velocity" or "gamma".
      fit: the dict of :func:`granjax.fit.fit_laws`, adding the fitted lines: over A omega the
        gas law (+1 slope), the liquid law (-1 slope) and their sum (solid); over Gamma the sum for
        each frequency, A omega = Gamma g / omega, in that frequency's colour.
      L, g: the box side (cm) and gravity (cm/s^2) of the laws.

    Returns:
      the Figure.
    """
    from .fit import combined_law, gas_law, liquid_law

    if x not in ("velocity", "gamma"):
        raise ValueError(f"x must be 'velocity' or 'gamma', got {x!r}")
    cols = _columns(points)
    fig = new_figure()
    ax = fig.add_subplot()
    protocols = cols.get("protocol", np.full(len(cols.get("velocity", [])), "fast"))
    for f, marker, colour, idx in _by_frequency(cols):
        for protocol, fill in (("fast", "none"), ("slow", colour)):
            sel = idx[np.asarray([str(p) == protocol for p in protocols[idx]], bool)]
            if len(sel):
                ax.plot(cols[x][sel].astype(float), cols["damping"][sel].astype(float), ls="none",
                        marker=marker, color=colour, mfc=fill, label=f"{f:g} Hz, {protocol}")
                _stderr_bars(ax, cols, x, sel, colour)
        if fit is not None and x == "gamma" and np.isfinite(fit.get("C_g", np.nan)) and np.isfinite(fit.get("C_l", np.nan)):
            gam = cols["gamma"][idx].astype(float)
            gs = np.geomspace(gam.min(), gam.max(), 100)
            v = gs * g / (2 * math.pi * f)
            ax.plot(gs, combined_law(v, fit["C_g"], fit["C_l"], L, g), color=colour, lw=0.8)
    if fit is not None and x == "velocity" and len(cols.get("velocity", [])):
        v_all = cols["velocity"].astype(float)
        vs = np.geomspace(v_all.min(), v_all.max(), 200)
        if np.isfinite(fit.get("C_g", np.nan)):
            ax.plot(vs, gas_law(vs, fit["C_g"], L), "k--", lw=0.8, label=f"$C_g$ = {fit['C_g']:.3g}")
        if np.isfinite(fit.get("C_l", np.nan)):
            ax.plot(vs, liquid_law(vs, fit["C_l"], g), "k-.", lw=0.8, label=f"$C_l$ = {fit['C_l']:.3g}")
        if np.isfinite(fit.get("minimum_velocity", np.nan)):
            ax.plot(vs, combined_law(vs, fit["C_g"], fit["C_l"], L, g), "k-", lw=1.2,
                    label=rf"sum, min at {fit['minimum_velocity']:.3g} cm/s")
    if x == "gamma":
        ax.axvline(1.0, color="grey", ls=":", lw=1)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(r"$A\omega$ (cm/s)" if x == "velocity" else r"$\Gamma = A\omega^2/g$")
    ax.set_ylabel("b (1/s)")
    add_legend(ax, fontsize=7, ncol=2)
    return save_figure(fig, path)


def _stderr_bars(ax, cols, x, sel, colour):
    """The standard error of a seed ensemble's mean b (``damping_stderr``), where there is one."""
    if "damping_stderr" not in cols:
        return
    err = cols["damping_stderr"][sel].astype(float)
    has = np.isfinite(err)
    if has.any():
        ax.errorbar(cols[x][sel][has].astype(float), cols["damping"][sel][has].astype(float), yerr=err[has],
                    ls="none", color=colour, lw=0.8, capsize=2)


def damper(points, path):
    """What the container feels against the drive (docs/damper.md): the loss factor eta =
    eta = M'' / M (left) and |M*| / M (right) over Gamma, log-log, one series per frequency, ok
    points whose value is positive and finite only, with the standard error of a seed
    ensemble's mean (``loss_factor_stderr``, ``mass_ratio_stderr``) where there is one.

    Args:
      points, path: the points (dicts, or a dict of columns); the PNG's path.

    Returns:
      the Figure.
    """
    cols = _columns(points)
    fig = new_figure(10.0, 4.2)
    panels = ((fig.add_subplot(1, 2, 1), "loss_factor", r"loss factor $\eta = M''/M$"),
              (fig.add_subplot(1, 2, 2), "mass_ratio", r"$|M^*| / M$"))
    for ax, key, label in panels:
        drawn = False
        for f, marker, colour, idx in _by_frequency(cols):
            order = idx[np.argsort(cols["gamma"][idx].astype(float))]
            x, y = cols["gamma"][order].astype(float), cols.get(key, np.full(len(cols["gamma"]), np.nan))[order]
            y = y.astype(float)
            keep = np.isfinite(x) & (x > 0) & np.isfinite(y) & (y > 0)
            if not keep.any():
                continue
            err = cols[f"{key}_stderr"][order].astype(float) if f"{key}_stderr" in cols else np.full(len(y), np.nan)
            ax.errorbar(x[keep], y[keep], yerr=np.where(np.isfinite(err[keep]), err[keep], 0.0), marker=marker,
                        color=colour, mfc="none", ls="-", lw=0.8, capsize=2, label=f"{f:g} Hz")
            drawn = True
        if not drawn:  # eta is NaN where M' <= 0
            ax.text(0.5, 0.5, "no point with a positive value", ha="center", va="center", transform=ax.transAxes)
        ax.axvline(1.0, color="grey", ls=":", lw=1)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(r"$\Gamma = A\omega^2/g$")
        ax.set_ylabel(label)
        add_legend(ax, fontsize=7)
    return save_figure(fig, path)


def phase_diagram(points, path, *, L=PAPER_BOX, g=GRAVITY, grain_radius=1.0, max_mismatch=0.1):
    """The paper's Fig. 4: b in grey scale over the scaled frequency omega/sqrt(g/L) (x) and
    the scaled amplitude A/L (y), log-log, with the regime lines Gamma = 1, A omega = sqrt(R g)
    (R the mean grain radius), A omega = sqrt(L g) and A = L. Lighter = more damping (white
    highest, as in the paper's Fig. 4a). Points
    whose two dissipation estimates differ by more than ``max_mismatch`` (not steady) carry a
    dot; failed points are red crosses.

    Args:
      points, path: the sweep's points, failed ones included; the PNG's path.
      L, g, grain_radius: the box side (cm), gravity (cm/s^2) and mean grain radius R (cm).
      max_mismatch: the relative mismatch above which a point is not steady.

    Returns:
      the Figure.
    """
    from matplotlib.colors import LogNorm

    cols = _columns(points, ok_only=False)
    omega = 2 * math.pi * cols["frequency"].astype(float)
    a = cols["velocity"].astype(float) / omega / L  # failed points have no measured columns
    w = omega / math.sqrt(g / L)
    b = cols["damping"].astype(float)
    fig = new_figure(6.0, 5.0)
    ax = fig.add_subplot()
    keep = np.isfinite(b) & (b > 0)
    if keep.any():
        art = ax.scatter(w[keep], a[keep], c=b[keep], cmap="Greys_r", norm=LogNorm(), marker="s", s=140,
                         edgecolors="0.3", linewidths=0.5)
        fig.colorbar(art, ax=ax, label="b (1/s)")
    if "power_mismatch" in cols:  # eq. (4) is a steady-state rate: mark where the bed was not steady
        unsteady = keep & (cols["power_mismatch"].astype(float) > max_mismatch)
        if unsteady.any():
            ax.scatter(w[unsteady], a[unsteady], marker=".", s=12, color="tab:blue",
                       label=f"not steady (power mismatch > {max_mismatch:.0%})")
    failed = ~keep
    if failed.any():
        ax.scatter(w[failed], a[failed], marker="x", s=50, color="tab:red", label="run stopped (failed)")
    ws = np.geomspace(min(w.min(), 0.3) if len(w) else 0.3, max(w.max(), 30.0) if len(w) else 30.0, 200)
    lines = [
        (1.0 / ws**2, r"$\Gamma = 1$", "-"),
        (math.sqrt(grain_radius / L) / ws, r"$A\omega = \sqrt{Rg}$", "--"),
        (1.0 / ws, r"$A\omega = \sqrt{Lg}$", "-."),
        (np.ones_like(ws), r"$A = L$", ":"),
    ]
    for y, label, ls in lines:
        ax.plot(ws, y, color="tab:red", ls=ls, lw=1, label=label)
    ax.set_xscale("log")
    ax.set_yscale("log")
    if len(a):
        ax.set_ylim(min(a.min(), 1e-3) / 1.5, max(a.max(), 1.0) * 1.5)
    ax.set_xlabel(r"$\omega / \sqrt{g/L}$")
    ax.set_ylabel(r"$A / L$")
    add_legend(ax, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=3)  # below: no point hidden
    return save_figure(fig, path)


def batch_throughput(bench: dict, path):
    """Total particle-steps per second against batch size (``granjax bench --batch``), with the
    single-scene figure of the same run as a line.

    Args:
      bench, path: :func:`granjax.bench.benchmark_batch`'s result; the PNG's path.

    Returns:
      the Figure.
    """
    rows = bench["batches"]
    fig = new_figure(5.0, 3.8)
    ax = fig.add_subplot()
    ax.plot([r["batch"] for r in rows], [r["particle_steps_per_second"] for r in rows], "o-", label="batch, total")
    ax.axhline(bench["single"], color="grey", ls="--", label="single scene (same run)")
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel("batch size B")
    ax.set_ylabel("particle-steps / s")
    ax.set_title(f"{bench['dtype']}, {bench['n_grains']} grains per scene", fontsize=9)
    add_legend(ax, fontsize=8)
    return save_figure(fig, path)


def variants(points, path, *, C_g=0.1, C_l=0.45, L=PAPER_BOX, g=GRAVITY):
    """b against A omega, one colour per scene variant (``variant`` key), log-log, with the
    paper's lines b = C_g A omega / L and b = C_l g / (A omega) (C_g = 0.1, C_l = 0.45).

    Args:
      points, path: the points (dicts, or a dict of columns); the PNG's path.
      C_g, C_l: the lines' constants.
      L, g: the box side (cm) and gravity (cm/s^2).

    Returns:
      the Figure.
    """
    cols = _columns(points)
    fig = new_figure()
    ax = fig.add_subplot()
    names = list(dict.fromkeys(str(v) for v in cols.get("variant", [])))
    for k, name in enumerate(names):
        sel = np.asarray([str(v) == name for v in cols["variant"]])
        ax.plot(cols["velocity"][sel].astype(float), cols["damping"][sel].astype(float), "o-", ms=4,
                label=name, color=f"C{k}")
    if len(cols.get("velocity", [])):
        v = np.geomspace(cols["velocity"].astype(float).min(), cols["velocity"].astype(float).max(), 100)
        ax.plot(v, C_g * v / L, "k--", lw=0.8, label=f"paper: {C_g:g} A$\\omega$/L")
        ax.plot(v, C_l * g / v, "k-.", lw=0.8, label=f"paper: {C_l:g} g/(A$\\omega$)")
    return _saved_against_drive(fig, ax, path, "b (1/s), container frame", fontsize=7)


def design_path(result: dict, path):
    """A damper design (:func:`granjax.design.design`'s result): the objective with its
    standard error at each iterate, the confirmation's baseline and optimum on fresh seeds
    beside them; and each parameter's path within its bounds (scaled to [0, 1]).

    Args:
      result, path: the design's result dict; the PNG's path.

    Returns:
      the Figure.
    """
    fig = new_figure(10.0, 4.0)
    ax, bx = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    steps = result["path"]
    it = np.arange(len(steps))
    per_mass = result.get("objective") == "damping_per_mass"
    ax.errorbar(it, [s["objective"] for s in steps], yerr=[s["objective_stderr"] for s in steps], marker="o",
                capsize=3, label="iterates (design seeds)")
    c = result.get("confirmation")
    if c:
        x = len(steps) + 0.5
        ax.errorbar([x - 0.15], [c["baseline_objective"]], yerr=[c["baseline_objective_stderr"]], marker="s",
                    color="k", capsize=3, linestyle="none", label="baseline, fresh seeds")
        ax.errorbar([x + 0.15], [c["optimum_objective"]], yerr=[c["optimum_objective_stderr"]], marker="*",
                    color="C3", markersize=10, capsize=3, linestyle="none",
                    label=f"optimum, fresh seeds: gain {c['gain']:.3f} +- {c['gain_stderr']:.3f}")
    ax.set_xlabel("iteration")
    ax.set_ylabel("b / M (1/(s g))" if per_mass else "damping b (1/s)")
    ax.set_title(f"f = {result['frequency']:g} Hz, A omega = {result['velocity']:g} cm/s")
    add_legend(ax, fontsize=8)
    for name, (lo, hi) in result["bounds"].items():
        u = [(s["theta"][name] - lo) / (hi - lo) for s in steps]
        bx.plot(it, u, marker="o", label=f"{name} in [{lo:.4g}, {hi:.4g}]")
    bx.set_ylim(-0.05, 1.05)
    bx.set_xlabel("iteration")
    bx.set_ylabel("parameter within its bounds (0: lower, 1: upper)")
    add_legend(bx, fontsize=8)
    return save_figure(fig, path)
