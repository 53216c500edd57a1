"""Slider apps for the notebooks. Each app wraps a pure figure function (tests call that function).

    smoothing_app()   δ (blending sharpness) and σ (indicator slope) on a slice through a cuboid
    fit_app(study)    one fit of a `csglab.faces.FaceStudy` (notebook 07): K_total, K−, faces, frame and
                      the loss (the kit's split, or the paper's joint gradient, fitted on demand)
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import ipywidgets as widgets
import matplotlib.pyplot as plt
import numpy as np
import torch
from matplotlib.figure import Figure

from csglab.csg import AXES, slice_field
from csglab.losses import LOSS_LABELS, LOSSES
from csglab.primitives import SIGMA, Primitives
from csglab.viz import face_label_image

if TYPE_CHECKING:
    from csglab.faces import FaceStudy


def plot_slice(ax, prims: Primitives, field: str = "occupancy", axis: str = "z", value: float = 0.0,
               extent: float = 1.0, resolution: int = 200, sigma: float = SIGMA, title: str | None = None):
    """Draw `slice_field` on ``ax`` with the zero level set (the surface) as a black contour."""
    v = slice_field(prims, field, axis, value, extent, resolution, sigma)
    names = [n for n in AXES if n != axis]
    if field == "occupancy":
        im = ax.imshow(v, origin="lower", extent=(-extent, extent, -extent, extent), cmap="viridis",
                       vmin=0, vmax=1)
        ax.contour(v, levels=[0.5], colors="k", linewidths=1, extent=(-extent, extent, -extent, extent))
    else:
        lim = float(np.abs(v).max())
        im = ax.imshow(v, origin="lower", extent=(-extent, extent, -extent, extent), cmap="RdBu",
                       vmin=-lim, vmax=lim)
        ax.contour(v, levels=[0.0], colors="k", linewidths=1, extent=(-extent, extent, -extent, extent))
    ax.set_xlabel(names[0])
    ax.set_ylabel(names[1])
    ax.set_title(title or f"{field}, {axis} = {value:g}")
    return im


def corner_profile(delta: float, sigma: float = SIGMA, n: int = 400) -> dict[str, np.ndarray]:
    """Along the diagonal through a unit cube's edge (x = y = t, z = 0): max_i h_i, Φ and C.

    Shows what δ does: Φ = LSE(δh)/δ ≥ max h, by up to log(2)/δ on the edge; and what σ does:
    C = sigmoid(−σΦ) goes from 1 to 0 over a band of width ~ 4/σ around Φ = 0."""
    cube = Primitives.cuboid([0, 0, 0], [1, 1, 1], sharpness=delta)
    t = torch.linspace(0.0, 0.8, n)
    pts = torch.stack((t, t, torch.zeros_like(t)), -1)
    with torch.no_grad():
        h = cube.halfspaces(pts)[:, 0]
        phi = cube.phi(pts)[:, 0]
    return {"t": t.numpy(), "max_h": h.amax(-1).numpy(), "phi": phi.numpy(),
            "indicator": torch.sigmoid(-sigma * phi).numpy()}


def smoothing_figure(delta: float = 100.0, sigma: float = SIGMA, resolution: int = 160) -> Figure:
    """Left: the indicator of a unit cube on the slice z = 0. Right: max h, Φ and C along the diagonal
    through its edge. Pure: returns a new figure."""
    if delta <= 0 or sigma <= 0:
        raise ValueError("delta and sigma must be > 0")
    cube = Primitives.cuboid([0, 0, 0], [1, 1, 1], sharpness=delta)
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    plot_slice(a, cube, "occupancy", extent=0.8, resolution=resolution, sigma=sigma,
               title=f"C(x) on z = 0 (δ = {delta:g}, σ = {sigma:g})")
    a.plot([0, 0.8], [0, 0.8], "w--", lw=1)
    p = corner_profile(delta, sigma)
    d = p["t"] * np.sqrt(2)
    b.plot(d, p["max_h"], label="max_i h_i (sharp polytope)")
    b.plot(d, p["phi"], label="Φ = LSE(δh)/δ")
    b.axhline(0, color="gray", lw=0.5)
    b.set_xlabel("distance from the centre along the diagonal")
    b.set_ylabel("Φ")
    b2 = b.twinx()
    b2.plot(d, p["indicator"], "k:", label="C = sigmoid(−σΦ)")
    b2.set_ylabel("C")
    b2.set_ylim(-0.05, 1.05)
    lines = b.get_lines()[:2] + b2.get_lines()
    b.legend(lines, [ln.get_label() for ln in lines], loc="lower left", fontsize=8)
    b.set_title("through the edge x = y = 0.5")
    fig.tight_layout()
    return fig


def smoothing_app() -> widgets.interactive:
    """Sliders for δ (log scale, 2–300) and σ (5–300) driving `smoothing_figure`."""
    return widgets.interactive(
        smoothing_figure,
        delta=widgets.FloatLogSlider(value=100.0, base=10, min=np.log10(2), max=np.log10(300), step=0.05,
                                     description="δ (sharpness)", continuous_update=False),
        sigma=widgets.FloatLogSlider(value=SIGMA, base=10, min=np.log10(5), max=np.log10(300), step=0.05,
                                     description="σ (slope)", continuous_update=False),
        resolution=widgets.fixed(160),
    )


def fit_figure(study: FaceStudy, k_total: int, k_neg: int, faces: int = 6, frame_index: int = 0,
               loss: str = "split") -> Figure:
    """One fit of ``study`` under ``loss`` (`csglab.faces.FaceStudy.fit`: "split" is the study's own,
    "joint" is fitted on first use): its face-label image, its label count against the bound (bars, log
    scale) and its depth error |d̂ − d|/d; a configuration the study lacks gets a figure saying so."""
    fig = Figure(figsize=(11, 3.2), layout="constrained")
    axes = fig.subplots(1, 3, width_ratios=[1.3, 0.7, 1.3])
    fit = study.fit(k_total, k_neg, faces, frame_index, loss)
    if fit is None:
        for ax in axes:
            ax.set_axis_off()
        fig.suptitle(f"({k_total}, {k_neg}, {faces} faces) was not fitted in this study", fontsize=10)
        return fig
    (r, rend), frame = fit, study.frames[frame_index]
    axes[0].imshow(face_label_image(rend.faces), interpolation="nearest")
    axes[0].set_title(f"face labels ({int(r.n_face_labels)} distinct)", fontsize=9)
    axes[0].set_axis_off()
    axes[1].bar([0, 1], [r.n_face_labels, r.face_label_bound], color=["C0", "C3"])
    axes[1].set_xticks([0, 1], ["measured", "bound"])
    axes[1].set_yscale("log")
    axes[1].set_title(f"{int(r.n_face_labels)} ≤ {int(r.face_label_bound)}", fontsize=9)
    d = np.where(frame.valid, frame.depth, 1.0)
    err = np.where(frame.valid, np.abs(rend.depth - d) / d, np.nan)
    im = axes[2].imshow(err, cmap="magma", vmin=0, vmax=0.2, interpolation="nearest")
    axes[2].set_title(f"|d̂ − d| / d: AbsRel {r.absrel:.4f}", fontsize=9)
    axes[2].set_axis_off()
    fig.colorbar(im, ax=axes[2], shrink=0.8)
    seg = "" if np.isnan(r.seg_acc) else f", SegAcc {r.seg_acc:.3f}"
    fig.suptitle(f"{study.result.frames[frame_index]}  K_total={k_total}, K−={k_neg}, {faces} faces, "
                 f"{loss} loss: PP {int(r.pp)} (model {int(r.pp_model)}), PN {int(r.pn)} "
                 f"(model {int(r.pn_model)}){seg}", fontsize=10)
    return fig


def fit_app(study: FaceStudy, frame_index: int = 0) -> widgets.interactive:
    """Sliders for K_total, K− and faces over the fits of ``study``, a frame picker and a loss toggle:
    each move redraws `fit_figure`; the study's own (split) fits redraw at once, a joint one is fitted
    the first time it is asked for (one descent of the study's steps)."""
    t = study.table
    ks, fs, ns = (sorted(int(v) for v in t[c].unique()) for c in ("k_total", "faces", "k_neg"))
    step = int(np.gcd.reduce(np.diff(ns))) if len(ns) > 1 else 1
    frames = {name: i for i, name in enumerate(study.result.frames)}
    return widgets.interactive(
        fit_figure, study=widgets.fixed(study),
        k_total=widgets.SelectionSlider(options=ks, value=ks[0], description="K_total",
                                        continuous_update=False),
        k_neg=widgets.IntSlider(value=ns[min(1, len(ns) - 1)], min=ns[0], max=ns[-1], step=step,
                                description="K−", continuous_update=False),
        faces=widgets.SelectionSlider(options=fs, value=fs[0], description="faces", continuous_update=False),
        frame_index=widgets.Dropdown(options=frames, value=frame_index, description="frame"),
        loss=widgets.ToggleButtons(options=[(LOSS_LABELS[v], v) for v in LOSSES], value="split",
                                   description="loss"))
