"""The network start against a random start (paper Fig. FineTune12, at kit scale): polish both
starts of each frame with a complete schedule and record the depth AbsRel along the way; and the
measured curve of start quality against training images (bench/bench_train_curve.py), drawn beside
the paper's budget."""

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

__all__ = ["compare_starts", "PAPER_IMAGES", "summarise_curve", "training_curve_figure", "trend_table"]

PAPER_IMAGES = 20000 * 96
"""Images the paper's networks see in training: 20000 iterations at batch 96 (Sec. Implementation Details)."""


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


def training_curve_figure(result: dict[str, Any], configs: list[str] | None = None,
                          polish_steps: tuple[int, ...] = (0, 100, 200)):
    """Mean AbsRel of the network start (raw and after ``polish_steps``) against training images seen
    (log axis), one panel per configuration and a line style per loss reading, with random + 200 and
    random + 1000 as horizontal lines and the paper's 1.92 M images marked. ``result``: the JSON that
    ``bench/bench_train_curve.py score`` writes (its ``summary``). Returns the Figure."""
    import matplotlib.pyplot as plt

    s = result["summary"]
    rows = list(s["network"].values())
    if configs is None:
        per_run: dict[tuple[str, str], int] = {}
        for r in rows:
            per_run[(r["run"], r["config"])] = per_run.get((r["run"], r["config"]), 0) + 1
        configs = sorted({c for (_, c), n in per_run.items() if n > 1}) or sorted({c for _, c in per_run})
    fig, axes = plt.subplots(1, len(configs), figsize=(5.2 * len(configs), 4.0), squeeze=False)
    colours = ("tab:gray", "tab:blue", "tab:green", "tab:purple")
    for ax, config in zip(axes[0], configs):
        for run, style in zip(sorted(result["runs"]), ("-", "--", ":")):
            rs = sorted((r for r in rows if r["run"] == run and r["config"] == config),
                        key=lambda r: r["images_seen"])
            for steps, colour in zip(polish_steps, colours):
                ax.plot([r["images_seen"] for r in rs], [r[f"absrel_{steps}"] for r in rs], style, marker="o",
                        ms=3, color=colour, label=f"{run}: network + {steps}")
        for steps, colour in (("200", "tab:orange"), ("1000", "tab:red")):
            v = s["random"].get(config, {}).get(steps)
            if v is not None:
                ax.axhline(v, color=colour, lw=1, ls="-.", label=f"random + {steps}")
        ax.axvline(PAPER_IMAGES, color="k", lw=1)
        ax.text(PAPER_IMAGES, 0.98, " paper\n 1.92 M", transform=ax.get_xaxis_transform(), va="top",
                fontsize=8)
        ax.set(xscale="log", xlabel="training images seen", ylabel="mean depth AbsRel",
               title=f"(K_total, K−) = ({config.replace(':', ', ')})")
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def trend_table(result: dict[str, Any]):
    """The curve's log-linear trend as a table, one row per (loss reading, configuration): the snapshots'
    range of training images, AbsRel of the last snapshot raw and after 100 polishing steps, the fitted change
    of AbsRel(network + 100) per tenfold of images, and the images at which that line would reach random +
    1000 steps (NaN where it does not fall), beside the paper's budget."""
    import pandas as pd

    s = result["summary"]
    rows = []
    for key, fit in s["trend"].items():
        run, config = key.split("/", 1)
        pts = sorted((r for r in s["network"].values() if r["run"] == run and r["config"] == config),
                     key=lambda r: r["images_seen"])
        cross = fit["net+100"]["images_to_random1000"]
        rows.append({"reading": run, "config": config, "snapshots": len(pts),
                     "images": f"{pts[0]['images_seen']:,}–{pts[-1]['images_seen']:,}",
                     "raw (last)": pts[-1]["absrel_0"], "net+100 (last)": pts[-1]["absrel_100"],
                     "random+1000": s["random"].get(config, {}).get("1000"),
                     "net+100 change per 10x images": fit["net+100"]["slope_per_decade"],
                     "images for net+100 = random+1000": np.nan if cross is None else cross,
                     "× paper's 1.92 M": np.nan if cross is None else cross / PAPER_IMAGES})
    columns = ["reading", "config", "snapshots", "images", "raw (last)", "net+100 (last)", "random+1000",
               "net+100 change per 10x images", "images for net+100 = random+1000", "× paper's 1.92 M"]
    return pd.DataFrame(rows, columns=columns).set_index(["reading", "config"])


def summarise_curve(rows: list[dict[str, Any]], random_steps: int = 1000) -> dict[str, Any]:
    """The training curve's summary from its score rows (bench/bench_train_curve.py: one row per frame, seed,
    start and polishing steps, with ``key``, ``start`` ("network" / "random"), ``steps``, ``absrel``, and for
    network starts ``run``, ``snapshot``, ``images_seen``, ``config``; raw network rows also ``delta_remove``,
    ``neg_per_pos``, ``n_face_labels``).

    Means per start key and step count on the first seed (every snapshot is scored on it, so the curve
    compares like with like) and on all seeds (``_all``: the last snapshots), the raw start's negatives and
    face labels, paired differences and wins against random + 1000 on the same (frame, seed), the trend."""
    import pandas as pd

    df = pd.DataFrame(rows)
    first = int(df.seed.min())
    out: dict = {"network": {}, "random": {}, "random_all": {}, "first_seed": first}
    rnd = df[df.start == "random"]
    for (key, steps), g in rnd.groupby(["key", "steps"]):
        config = key.split("/", 1)[1]
        out["random"].setdefault(config, {})[str(steps)] = float(g[g.seed == first].absrel.mean())
        out["random_all"].setdefault(config, {})[str(steps)] = float(g.absrel.mean())
    net = df[df.start == "network"]
    for key, g in net.groupby("key"):
        m = {k: g.iloc[0][k] for k in ("run", "snapshot", "config")}
        m = {"run": str(m["run"]), "steps": int(m["snapshot"]), "config": str(m["config"]),
             "images_seen": int(g.iloc[0]["images_seen"])}
        row = {**m, "n": int((g.steps == 0).sum()), "seeds": sorted(int(v) for v in g.seed.unique())}
        for steps, h in g.groupby("steps"):
            row[f"absrel_{steps}"] = float(h[h.seed == first].absrel.mean())
            row[f"absrel_{steps}_all"] = float(h.absrel.mean())
        raw = g[g.steps == 0]
        if raw.delta_remove.notna().any():
            row.update(delta_remove_mean=float(raw.delta_remove.mean()),
                       delta_remove_positive=float((raw.delta_remove > 0).mean()),
                       neg_per_pos_mean=float(raw.neg_per_pos.mean()))
        row["n_face_labels_mean"] = float(raw.n_face_labels.mean())
        for steps in sorted(set(g.steps) - {0}):
            ref = rnd[(rnd.key == f"random/{m['config']}") & (rnd.steps == random_steps)]
            ref = ref.set_index(["frame", "seed"]).absrel
            mine = g[g.steps == steps].set_index(["frame", "seed"]).absrel
            d = (mine - ref.reindex(mine.index)).dropna()
            row[f"vs_random{random_steps}_{steps}"] = {"d_mean": float(d.mean()), "wins": int((d < 0).sum()),
                                             "of": int(len(d))}
        out["network"][key] = row
    out["trend"] = _trend(out["network"], out["random"], str(random_steps))
    return out


def _trend(network: dict, random: dict, reference: str) -> dict:
    """Per run and configuration: least squares AbsRel(net + 100) = a + b·log10(images seen) over the
    snapshots, and the images where it would reach random + 1000 (None when it does not fall)."""
    out = {}
    groups: dict = {}
    for r in network.values():
        groups.setdefault((r["run"], r["config"]), []).append(r)
    for (run, config), rs in groups.items():
        rs = sorted(rs, key=lambda r: r["images_seen"])
        if len(rs) < 3:
            continue
        x = np.log10([r["images_seen"] for r in rs])
        fit = {}
        for s in (0, 100, 200):
            if any(f"absrel_{s}" not in r for r in rs):
                continue
            y = np.array([r[f"absrel_{s}"] for r in rs])
            b, a = np.polyfit(x, y, 1)
            target = random.get(config, {}).get(reference)
            cross = None if b >= 0 or target is None else float(10 ** ((target - a) / b))
            fit[f"net+{s}"] = {"intercept": float(a), "slope_per_decade": float(b),
                               "images_to_random1000": cross}
        out[f"{run}/{config}"] = fit
    return out
