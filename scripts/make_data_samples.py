"""Regenerate ``data_samples/`` bit for bit: ``python scripts/make_data_samples.py [--out DIR]``.

Rooms come from seed stream "sample" (seeds 0..23); training sets use other streams
(see ``csglab.synth``), so they never contain these scenes.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from tqdm import tqdm

from csglab.synth import data_sample_names, write_data_sample

DEFAULT_OUT = Path(__file__).resolve().parent.parent / "data_samples"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT,
                        help=f"folder to write the frames into (default {DEFAULT_OUT})")
    out = parser.parse_args().out
    for name in tqdm(data_sample_names(), desc="data_samples"):
        write_data_sample(name, out)
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    print(f"{out}: {size / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
