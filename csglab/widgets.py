"""Slider apps for the notebooks. Each app wraps a pure figure function (tests call that function).

    smoothing_app()   δ (blending sharpness) and σ (indicator slope) on a slice through a cuboid
"""

from __future__ import annotations

import ipywidgets as widgets
import matplotlib.pyplot as plt
import numpy as np
import torch
from matplotlib.figure import Figure

from csglab.csg import AXES, slice_field
from csglab.primitives import SIGMA, Primitives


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
