"""Evaluation over a dataset of real frames, laid out as the paper's Table nyu_full (Sec. Experiments).

`evaluate_frames` runs the zoo (`csglab.ensemble.ensemble`, both strategies) on every frame folder of a
dataset (``DIR/<id>/{rgb.png|rgb.jpg, depth.png, camera.json}``, the layout of ``data_samples`` and
``../shared/real_rgbd``) and appends each finished frame's rows, one JSON line per (frame, model), to a
JSON-lines file in one write, so a run killed at any moment loses at most the frame in flight and
``resume`` skips what is done. A frame that cannot be read (no valid depth, a corrupt file, a missing or
broken camera) becomes one ``failed`` row with the reason, and the run goes on. `summary_table` reads the rows
back into the table's layout — one row per configuration, then pos / pos+neg × S→R / R→S — with the paper's
NYUv2 numbers beside the kit's. ``python -m csglab evaluate`` is the command line (`add_parser`).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from csglab.ensemble import PAPER_ZOO, Config, ensemble

__all__ = ["PAPER_NYU_FULL", "frame_folders", "evaluate_frames", "read_rows", "summary_table", "markdown",
           "add_parser"]

PAPER_NYU_FULL: dict[str, tuple[float, float, float, float]] = {
    "12:0": (0.0622, 34.4, 26.3, 0.651), "12:4": (0.0597, 34.5, 26.3, 0.68),
    "12:8": (0.064, 35.7, 27.2, 0.666),
    "24:0": (0.052, 33, 25, 0.7), "24:4": (0.0504, 33, 24.9, 0.726), "24:8": (0.0486, 32.7, 24.6, 0.742),
    "24:12": (0.0514, 33.4, 25.3, 0.724), "24:16": (0.0506, 33.8, 25.7, 0.724),
    "24:20": (0.0508, 33.9, 25.6, 0.709), "36:0": (0.0484, 32.3, 24.4, 0.723),
    "36:4": (0.0467, 32.3, 24.3, 0.752), "36:8": (0.0469, 32.2, 24.2, 0.757),
    "36:12": (0.0452, 32.1, 24, 0.765), "36:16": (0.0462, 32.3, 24.3, 0.756),
    "36:20": (0.0463, 32.6, 24.5, 0.756), "36:24": (0.0464, 32.8, 24.6, 0.748),
    "36:28": (0.0466, 32.8, 24.7, 0.745), "36:32": (0.047, 33, 24.8, 0.735),
    "pos S→R": (0.0527, 33, 24.9, 0.7), "pos+neg S→R": (0.0492, 32.9, 24.7, 0.733),
    "pos R→S": (0.0476, 32.3, 24.4, 0.72), "pos+neg R→S": (0.0417, 31.9, 24, 0.756),
}
"""The paper's Table nyu_full (NYUv2, 654 test frames, 6 faces): AbsRel, normals mean, median (°), SegAcc."""
METRICS = ("absrel", "normal_mean", "normal_median", "seg_acc")


def frame_folders(root: str | os.PathLike) -> list[Path]:
    """The frame folders of a dataset: every sub-folder of ``root``, sorted (ValueError when ``root`` is no
    folder or has none). A folder that turns out unreadable is reported by `evaluate_frames`, not here."""
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"--frames {root} is not a folder of frame folders")
    folders = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    if not folders:
        raise ValueError(f"--frames {root} holds no frame folders (DIR/<id>/rgb.png, depth.png, camera.json)")
    return folders


def read_rows(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The rows of a JSON-lines file (none when it does not exist)."""
    p = Path(path)
    return [json.loads(line) for line in p.read_text().splitlines() if line.strip()] if p.is_file() else []


def _append(path: Path, rows: list[dict[str, Any]]) -> None:
    """Append whole lines in one write (O_APPEND): a kill leaves the file with whole lines only."""
    data = "".join(json.dumps(r) + "\n" for r in rows).encode()
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
    try:
        os.write(fd, data)
    finally:
        os.close(fd)


def evaluate_frames(folders: Sequence[Path], rows_path: str | os.PathLike,
                    configs: Sequence[Config] = PAPER_ZOO, steps: int = 200,
                    zoo: str | os.PathLike | None = None, seed: int = 0,
                    size: tuple[int, int] = (120, 160), n_free: int = 250_000, resume: bool = False,
                    progress: bool = True) -> list[dict[str, Any]]:
    """Run the zoo with both strategies on each frame folder at ``size`` and append its rows to ``rows_path``:
    one ``model`` row per configuration (the ensemble table's start, misclassified, AbsRel, normals, SegAcc,
    seconds) with ``r2s`` / ``s2r`` flags for the models the strategies chose, or one ``failed`` row with the
    reason. ``resume`` skips the frames already in the file; without it an existing file is an error."""
    from tqdm.auto import tqdm

    from csglab.data import load_frame_dir

    rows_path = Path(rows_path)
    done = {r["frame"] for r in read_rows(rows_path)}
    if done and not resume:
        raise ValueError(f"{rows_path} already holds {len(done)} frames: pass --resume to go on with it")
    rows_path.parent.mkdir(parents=True, exist_ok=True)
    out = []
    for folder in tqdm([f for f in folders if f.name not in done], desc="frames", disable=not progress):
        t0 = time.perf_counter()
        try:
            frame = load_frame_dir(folder).resized(*size)
            res = ensemble(frame, configs, "both", zoo, steps, seed, n_free, keep_renderings=False)
        except ValueError as e:
            rows = [{"frame": folder.name, "status": "failed", "reason": " ".join(str(e).split())}]
        else:
            picks = {s: int(g.row.iloc[0]) for s, g in res.choices.groupby("strategy")}
            cols = ["config", "k_total", "k_neg", "start", "misclassified", *METRICS, "n_face_labels"]
            rows = [{"frame": folder.name, "status": "model", **{k: _plain(r[k]) for k in cols},
                     "r2s": i == picks.get("r2s"), "s2r": i == picks.get("s2r"),
                     "frame_seconds": round(time.perf_counter() - t0, 2)}
                    for i, r in res.table.iterrows()]
        _append(rows_path, rows)
        out += rows
    return out


def _plain(v: Any) -> Any:
    if isinstance(v, (np.floating, float)):
        return None if not np.isfinite(v) else float(v)
    return int(v) if isinstance(v, np.integer) else v


def summary_table(rows: list[dict[str, Any]]) -> pd.DataFrame:
    """Table nyu_full's layout from `evaluate_frames` rows: one row per configuration (means over the
    frames), then pos S→R, pos+neg S→R, pos R→S, pos+neg R→S (pos: the positives-only models, chosen among
    themselves), each with the mean K_total / K− chosen and the paper's numbers beside (``paper_*``)."""
    df = pd.DataFrame([r for r in rows if r.get("status") == "model"])
    if df.empty:
        raise ValueError("no evaluated frames in these rows")
    out = []
    for config, g in df.groupby("config", sort=False):
        out.append({"method": config, "k_total": g.k_total.mean(), "k_neg": g.k_neg.mean(), "frames": len(g),
                    **{m: g[m].mean() for m in METRICS}})
    for strategy, key in (("S→R", "misclassified"), ("R→S", "absrel")):
        for name, part in (("pos", df[df.k_neg == 0]), ("pos+neg", df)):
            if part.empty or part[key].isna().all():
                continue
            pick = part.loc[part.groupby("frame")[key].idxmin()]
            out.append({"method": f"{name} {strategy}", "k_total": pick.k_total.mean(),
                        "k_neg": pick.k_neg.mean(), "frames": len(pick),
                        **{m: pick[m].mean() for m in METRICS}})
    table = pd.DataFrame(out)
    for j, m in enumerate(METRICS):
        table[f"paper_{m}"] = [PAPER_NYU_FULL.get(k, (np.nan,) * 4)[j] for k in table.method]
    return table.set_index("method")


def markdown(table: pd.DataFrame, digits: int = 4) -> str:
    """A table as GitHub Markdown (numbers rounded to ``digits``; NaN as a dash)."""
    def cell(v: Any) -> str:
        if isinstance(v, float):
            return "–" if not np.isfinite(v) else f"{v:.{digits}g}" if abs(v) >= 1 else f"{v:.{digits}f}"
        return str(v)

    head = [table.index.name or "", *map(str, table.columns)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join([str(i), *(cell(v) for v in row)]) + " |" for i, row in table.iterrows()]
    return "\n".join(lines) + "\n"


def add_parser(sub: Any) -> None:
    """``csglab evaluate``: the zoo over a folder of frames, resumable, with Table nyu_full beside."""
    from csglab import cliargs

    p = sub.add_parser("evaluate", help="run the zoo over a folder of frames and print Table nyu_full",
                       description=__doc__.splitlines()[0] + " Rows go to OUT/rows.jsonl (resumable), the "
                       "table to OUT/table.csv and OUT/table.md.")
    p.add_argument("--frames", metavar="DIR", type=Path, required=True, help="folder of frame folders")
    p.add_argument("--configs", metavar="LIST", type=cliargs.configs, default="paper")
    p.add_argument("--steps", metavar="S", type=cliargs.positive, default=200)
    p.add_argument("--zoo", metavar="PATH", default=None, help="as for `ensemble` (default: the shipped zoo)")
    p.add_argument("--seed", metavar="SEED", type=cliargs.seed, default=0)
    p.add_argument("--size", metavar="HxW", type=cliargs.size, default=(120, 160))
    p.add_argument("--n-free", metavar="N", type=cliargs.positive, default=250_000)
    p.add_argument("--resume", action="store_true", help="go on with OUT/rows.jsonl")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--out", metavar="DIR", type=cliargs.out_folder, required=True)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from csglab import cliargs
    from csglab.atomic import write_bytes

    configs = cliargs.configs(args.configs) if isinstance(args.configs, str) else args.configs
    zoo = cliargs.zoo(args.zoo)
    folders = frame_folders(args.frames)
    rows_path = args.out / "rows.jsonl"
    evaluate_frames(folders, rows_path, configs, args.steps, zoo, args.seed, args.size, args.n_free,
                    args.resume, progress=not args.quiet)
    rows = read_rows(rows_path)
    failed = [r for r in rows if r.get("status") == "failed"]
    table = summary_table(rows)
    write_bytes(args.out / "table.csv", table.to_csv().encode())
    write_bytes(args.out / "table.md", markdown(table).encode())
    if not args.quiet:
        print(table.round(4).to_string())
        for r in failed:
            print(f"failed: {r['frame']}: {r['reason']}")
    return 0
