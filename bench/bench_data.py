"""Timings of the data path (targets on a 2-core CPU): one 240x320 room scene
generated and rendered (<= 2 s) and ``make_samples`` on a 240x320 frame (<= 0.5 s).

Prints one JSON object; each number is the median of ``--repeats`` runs, in seconds.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections.abc import Callable

import trimesh

from csglab import data, synth
from csglab.sampling import make_samples


def median_time(fn: Callable[[], object], repeats: int) -> float:
    fn()  # warm-up (imports, Embree set-up)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--repeats", type=int, default=5)
    a = p.parse_args()
    room = synth.room_scene(0)
    real = data.load_real_frame()
    out: dict[str, object] = {
        "repeats": a.repeats,
        "embree": bool(trimesh.ray.has_embree),
        "room_scene_240x320_s": median_time(lambda: synth.room_scene(1), a.repeats),
        "make_room_s": median_time(lambda: synth.make_room(1), a.repeats),
        "make_samples_room_240x320_1M_s": median_time(lambda: make_samples(room), a.repeats),
        "make_samples_room_240x320_100k_s": median_time(
            lambda: make_samples(room, n_free=100_000), a.repeats
        ),
        "n_samples_room_1M": len(make_samples(room)),
    }
    if real is not None:
        r = real.resized(240, 320)
        out["make_samples_real_240x320_1M_s"] = median_time(lambda: make_samples(r), a.repeats)
        out["real_valid_fraction_640x480"] = round(real.valid_fraction, 4)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
