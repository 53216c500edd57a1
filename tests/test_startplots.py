"""Notebook 05's figures (csglab.startplots) compute what the notebook's cells used to compute inline."""

from __future__ import annotations

import numpy as np

from csglab import startplots
from csglab.data import load_sample
from csglab.fit import random_start
from csglab.metrics import absrel
from csglab.render import render
from csglab.sampling import make_samples


def test_raw_starts_scores_every_start_and_shows_the_chosen_ones():
    frames = [load_sample(n).resized(24, 32) for n in ("room_000", "room_001")]
    samples = [make_samples(f, n_free=5_000) for f in frames]
    starts = {name: [random_start(6, 2, seed=seed, samples=s) for s in samples]
              for name, seed in (("network", 1), ("random", 2), ("untrained", 3))}
    raw, fig = startplots.raw_starts(frames, samples, starts, shown=("network", "random"))
    for name, prims in starts.items():
        want = [absrel(f, render(p, f.camera, normalisation=s.normalisation))
                for f, s, p in zip(frames, samples, prims, strict=True)]
        assert np.allclose(raw[name], want), name
    titles = [ax.get_title() for ax in fig.axes if ax.get_title()]
    assert len(titles) == 2 * 4 and not any(t.startswith("untrained") for t in titles)


def test_curve_figures_draw_each_series():
    history = {"train": [{"step": i, "loss": 1.0 / (i + 1)} for i in range(10)],
               "val": [{"step": i, "loss": 0.5 / (i + 1)} for i in (0, 5, 9)]}
    fig = startplots.loss_figure(history)
    assert [len(line.get_xdata()) for line in fig.axes[0].get_lines()] == [10, 3]
    curves = {name: {"steps": [0, 10, 20], "absrel": np.array([[0.3, 0.2, 0.1], [0.4, 0.25, 0.15]])}
              for name in ("network", "random")}
    fig = startplots.start_curves_figure(curves)
    ax = fig.axes[0]
    assert ax.get_yscale() == "log" and len(ax.get_lines()) == 2
    assert np.allclose(ax.get_lines()[0].get_ydata(), [0.35, 0.225, 0.125])
