"""Regenerate ``data_samples/`` bit for bit: ``python scripts/make_data_samples.py [OUT]``.

Rooms come from seed stream "sample" (seeds 0..23); training sets use other streams
(see ``csglab.synth``), so they never contain these scenes.
"""

from __future__ import annotations

import sys
from pathlib import Path

from tqdm import tqdm

from csglab.synth import data_sample_names, write_data_sample


def main() -> None:
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parent.parent / "data_samples"
    for name in tqdm(data_sample_names(), desc="data_samples"):
        write_data_sample(name, out)
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    print(f"{out}: {size / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
