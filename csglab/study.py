"""The network start against a random start (paper Fig. FineTune12, at kit scale): polish both
starts of each frame with a complete schedule and record the depth AbsRel along the way."""

from __future__ import annotations

import os
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from csglab.data import RGBDFrame
from csglab.fit import polish, random_start
from csglab.metrics import absrel
from csglab.net import PrimitiveNet, load_model, predict_start
from csglab.primitives import Primitives
from csglab.render import render
from csglab.sampling import Samples, make_samples

__all__ = ["compare_starts"]


def compare_starts(model: PrimitiveNet | str | os.PathLike, frames: list[RGBDFrame], network_steps: int = 50,
                   random_steps: int = 200, every: int = 10, seed: int = 0, n_free: int = 100_000,
                   size: tuple[int, int] | None = None, progress: bool = False) -> dict[str, Any]:
    """The paper's Fig. FineTune12 at kit scale: depth AbsRel against polishing steps from the
    network's prediction (`predict_start`, a ``network_steps`` schedule) and from a random start
    (`csglab.fit.random_start`, same seed, a ``random_steps`` schedule), on each frame.

    Each run is one complete `csglab.fit.polish` schedule (warm-up over 25%, lr halved at 50% and 75%);
    AbsRel (`csglab.metrics.absrel` of a `csglab.render.render`) is taken every ``every`` steps and at
    the start. Returns {"network": {"steps": [...], "absrel": (F, S)}, "random": {...}, "names": [...]}.
    """
    if not isinstance(model, PrimitiveNet):
        model, cfg = load_model(model)
        size = tuple(cfg["size"]) if size is None else size
    runs = {"network": network_steps, "random": random_steps}
    curves: dict[str, list[list[float]]] = {"network": [], "random": []}
    for frame in tqdm(frames, desc="frames", disable=not progress):
        samples = make_samples(frame, n_free=n_free, seed=seed)

        def score(p: Primitives, frame: RGBDFrame = frame, samples: Samples = samples) -> dict[str, float]:
            return {"absrel": absrel(frame, render(p, frame.camera, normalisation=samples.normalisation))}

        starts = {"network": predict_start(model, frame, size),
                  "random": random_start(model.k_total, model.k_neg, model.faces, seed=seed, samples=samples,
                                         mode=model.mode)}
        for name, p0 in starts.items():
            fit = polish(p0, samples, steps=runs[name], seed=seed, metrics_every=every, metrics_fn=score,
                         progress=False)
            curves[name].append([score(p0)["absrel"]] + [m["absrel"] for m in fit.metrics])
    out: dict[str, Any] = {"names": [f.name for f in frames]}
    for name, steps in runs.items():
        out[name] = {"steps": [0] + list(range(every, steps, every)) + [steps],
                     "absrel": np.asarray(curves[name])}
    return out
