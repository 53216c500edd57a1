"""NYU Depth v2's labelled ``.mat`` (Silberman et al., ECCV 2012): its frames as `csglab.data.RGBDFrame`
and its official train / test split (``splits.mat``)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from csglab.data import NYU_CAMERA, Camera, RGBDFrame, _require_file

__all__ = ["load_nyu_mat", "nyu_frame_count", "nyu_split", "NYU_N_TRAIN", "NYU_N_TEST"]

#: Sizes of the standard NYU Depth v2 labelled split (Silberman et al. 2012, ``splits.mat``).
NYU_N_TRAIN, NYU_N_TEST = 795, 654


def _h5_string(f: Any, ref: Any) -> str:
    arr = np.asarray(f[ref]).ravel()
    return "".join(chr(int(c)) for c in arr)


def _open(path: str | os.PathLike) -> Any:
    """The labelled ``.mat`` opened with h5py, or ValueError naming the file when it is missing, not HDF5
    (MATLAB v7.3) or has no ``images`` / ``depths``."""
    import h5py

    p = _require_file(path)
    try:
        f = h5py.File(p, "r")
    except OSError as e:  # h5py: "file signature not found" and the like
        raise ValueError(f"{p} is not an NYU Depth v2 labelled .mat (HDF5 / MATLAB v7.3) file: {e}") from None
    for key in ("images", "depths"):
        if key not in f:
            f.close()
            raise ValueError(f"{p} is not an NYU Depth v2 labelled file (no {key!r} dataset)")
    return f


def nyu_frame_count(path: str | os.PathLike) -> int:
    """How many frames the labelled ``.mat`` holds (1449 in the official file)."""
    with _open(path) as f:
        return int(f["images"].shape[0])


def load_nyu_mat(
    path: str | os.PathLike,
    index: int,
    *,
    raw_depth: bool = False,
    camera: Camera = NYU_CAMERA,
) -> RGBDFrame:
    """Frame ``index`` (0-based) of the official ``nyu_depth_v2_labeled.mat`` (HDF5 / v7.3).

    MATLAB stores arrays column-major, so h5py sees ``images`` as (N, 3, W, H) and
    ``depths`` as (N, W, H); we transpose to (H, W). ``depths`` are the inpainted maps;
    ``raw_depth=True`` reads ``rawDepths`` (with holes) instead. Instance ids enumerate
    the (class label, instance) pairs; ``classes`` maps them to NYU class names.
    """
    p = Path(path)
    with _open(p) as f:
        n = f["images"].shape[0]
        if not 0 <= index < n:
            raise ValueError(f"NYU index {index} out of range 0..{n - 1}")
        rgb = np.asarray(f["images"][index]).transpose(2, 1, 0)
        dkey = "rawDepths" if raw_depth else "depths"
        if dkey not in f:
            raise ValueError(f"{p} has no {dkey!r} dataset")
        depth = np.asarray(f[dkey][index], dtype=np.float32).T
        labels = classes = None
        if "labels" in f:
            cls = np.asarray(f["labels"][index]).T.astype(np.int64)
            inst = (
                np.asarray(f["instances"][index]).T.astype(np.int64)
                if "instances" in f
                else np.zeros_like(cls)
            )
            names = [_h5_string(f, r) for r in np.asarray(f["names"]).ravel()] if "names" in f else []
            key = cls * 65536 + inst
            uniq, inv = np.unique(key, return_inverse=True)
            ids = np.arange(len(uniq), dtype=np.int32) + (0 if uniq[0] == 0 else 1)
            labels = ids[inv.reshape(cls.shape)]
            classes = {}
            for i, k in zip(ids, uniq, strict=True):
                c = int(k // 65536)
                if c > 0:
                    classes[int(i)] = names[c - 1] if c - 1 < len(names) else f"class_{c}"
    camera.check_image(*depth.shape, what="NYU depth map")
    return RGBDFrame(
        rgb=rgb,
        depth=depth,
        valid=depth > 0,
        camera=camera,
        labels=labels,
        classes=classes,
        name=f"nyu_{index:04d}",
    )


def nyu_split(split: str, splits_mat_path: str | os.PathLike) -> np.ndarray:
    """0-based frame indices of the standard 795 / 654 ``"train"`` / ``"test"`` split.

    ``splits_mat_path`` is the official ``splits.mat`` (MATLAB v5, 1-based ``trainNdxs`` /
    ``testNdxs``) distributed with NYU Depth v2.
    """
    from scipy.io import loadmat

    if split not in ("train", "test"):
        raise ValueError(f"split must be 'train' or 'test', got {split!r}")
    try:
        m = loadmat(_require_file(splits_mat_path))
    except (ValueError, TypeError, OSError) as e:
        raise ValueError(f"{splits_mat_path} is not a MATLAB .mat file (NYU splits.mat): {e}") from None
    key = "trainNdxs" if split == "train" else "testNdxs"
    if key not in m:
        raise ValueError(f"{splits_mat_path} has no {key!r} (not an NYU splits.mat)")
    idx = np.asarray(m[key]).ravel().astype(np.int64) - 1
    expected = NYU_N_TRAIN if split == "train" else NYU_N_TEST
    if len(idx) != expected:
        raise ValueError(f"{key} has {len(idx)} indices, the standard split has {expected}")
    return idx
