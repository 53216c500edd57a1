"""Training the network start (paper Sec. Implementation Details; DESIGN.md, Network).

The paper trains one ResNet-18 encoder-decoder (`csglab.net`) per (K_total, K−) with AdamW,
lr 2e-4, batch 96, mixed precision, 20000 iterations at 240×320, random flip, scale and crop, on the
*same losses as descent* (`csglab.losses`): the network is trained to output primitives whose
occupancy explains each training image's samples. No ground-truth primitives exist; the samples are
the supervision. The kit trains on a few hundred synthetic rooms (`csglab.synth`, stream "train",
whose seeds never produce a ``data_samples`` room) or on NYUv2's labelled ``.mat`` when a user has it.

Throughput. Per scene the samples are drawn once (`make_samples`) and kept as *metric* pools: surface
points with their pixels and free-space points with their depth-test labels. An augmented view
(crop → resize → flip) then only needs cheap tensor work on the pools:

* crop window (top, left, h, w) resized to H×W: fx' = fx·W/w, cx' = (cx − left + ½)·W/w − ½;
  surface samples keep their pixel if it lies in the window, free samples if they project into it;
* horizontal flip: the image is mirrored, so is the scene: x → −x in the camera frame and
  cx → W − 1 − cx (the principal point mirrors about the image centre);
* the view's normalisation is recomputed from its own depth map (`sampling.normalise`), and the pools
  are mapped into it: p' = (p − c')·s'; inside / outside samples p' ± ε·r̂ along the unit camera ray,
  exactly as `make_samples` builds them.

Checkpoints (`csglab.net.save_checkpoint`) are written atomically every ``checkpoint_every`` steps
and at the end, with the optimiser and random-generator state, so `train(..., resume=True)`
continues a run bit-for-bit as if it had not stopped.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor
from torchvision import tv_tensors
from torchvision.transforms import v2
from torchvision.transforms.v2 import functional as TF

from csglab.atomic import atomic_path, write_bytes
from csglab.data import Camera, RGBDFrame, cache_dir, load_frame_dir, load_nyu_mat, nyu_split, parse_size
from csglab.losses import LossWeights, loss_terms
from csglab.net import PrimitiveNet, check_input_size, load_checkpoint, prepare_input, save_checkpoint
from csglab.primitives import Primitives, default_mode
from csglab.sampling import (
    KIND_FREE,
    KIND_INSIDE,
    KIND_OUTSIDE,
    Samples,
    free_space_box,
    make_samples,
    normalise,
    point_cloud,
)

__all__ = [
    "Crop",
    "random_crop",
    "augment_frame",
    "ScenePool",
    "scene_pool",
    "view_samples",
    "SceneSet",
    "load_scene_set",
    "TrainConfig",
    "TrainResult",
    "train",
    "make_batch",
    "batch_loss",
    "validate",
    "pick_device",
    "load_model",
    "predict_start",
    "compare_starts",
    "polish_and_score",
    "add_train_arguments",
    "run_train",
    "add_checkpoint_argument",
    "network_start",
    "cli_train",
]


# ------------------------------------------------------------------------------ augmentation


@dataclass(frozen=True)
class Crop:
    """An augmentation: the window (top, left, height, width) of the input frame, resized to the
    output size, then mirrored left-right when ``flip``. The identity is the whole frame, no flip."""

    top: int
    left: int
    height: int
    width: int
    flip: bool = False

    @classmethod
    def identity(cls, height: int, width: int) -> Crop:
        return cls(0, 0, int(height), int(width), False)


def random_crop(height: int, width: int, generator: torch.Generator, scale: tuple[float, float] = (0.8, 1.0),
                flip: bool = True) -> Crop:
    """A random `Crop` of an (height, width) frame: side scale s ~ U(scale) (aspect kept), window
    position uniform, flip with probability ½ (when ``flip``). Deterministic given ``generator``.

    s ≥ 0.5 keeps a centred principal point inside every window."""
    lo, hi = scale
    if not 0.5 <= lo <= hi <= 1.0:
        raise ValueError(f"crop scale range must satisfy 0.5 ≤ lo ≤ hi ≤ 1, got {scale}")
    u = torch.rand(4, generator=generator, dtype=torch.float64).tolist()
    s = lo + (hi - lo) * u[0]
    h, w = max(1, round(s * height)), max(1, round(s * width))
    top = min(int(u[1] * (height - h + 1)), height - h)
    left = min(int(u[2] * (width - w + 1)), width - w)
    return Crop(top, left, h, w, bool(flip and u[3] < 0.5))


def _crop_camera(camera: Camera, crop: Crop, size: tuple[int, int]) -> Camera:
    """Intrinsics after `Crop`: shift by the window, `Camera.scaled` to ``size``, mirror if flipped."""
    h_out, w_out = size
    cam = Camera(camera.fx, camera.fy, camera.cx - crop.left, camera.cy - crop.top, crop.width,
                 crop.height, camera.depth_scale).scaled(w_out, h_out)
    if crop.flip:
        cam = replace(cam, cx=w_out - 1 - cam.cx)
    return cam


def augment_frame(frame: RGBDFrame, crop: Crop, size: tuple[int, int] | None = None) -> RGBDFrame:
    """The frame seen through ``crop`` at ``size`` = (H, W) (default: the frame's size), with
    torchvision.transforms.v2: RGB resampled bilinearly, depth / validity / labels / normals by
    nearest-exact (the pixel-centre rule of `Camera.scaled`, never mixing a depth with a hole), the
    intrinsics following (`_crop_camera`); a flip mirrors the normals' x too."""
    size = (frame.height, frame.width) if size is None else (int(size[0]), int(size[1]))
    c = crop
    if not (0 <= c.top and 0 <= c.left and c.height >= 1 and c.width >= 1
            and c.top + c.height <= frame.height and c.left + c.width <= frame.width):
        raise ValueError(f"crop {c} does not fit a {frame.width}x{frame.height} frame")

    # Depth, validity, labels and normals travel as one float32 stack (nearest copies values exactly;
    # labels are < 2^16). A plain tensor, not a tv_tensors.Mask: v2 resizes masks with "nearest"
    # (⌊i·h/H⌋), we want the pixel-centre rule "nearest-exact" (⌊(i+½)·h/H⌋) of Camera.scaled.
    parts = [frame.depth[None], frame.valid[None].astype(np.float32)]
    if frame.labels is not None:
        parts.append(frame.labels[None].astype(np.float32))
    if frame.normals is not None:
        parts.append(frame.normals.transpose(2, 0, 1))
    stack = torch.from_numpy(np.concatenate(parts, 0).astype(np.float32))
    stack = TF.resized_crop(stack, c.top, c.left, c.height, c.width, list(size),
                            interpolation=v2.InterpolationMode.NEAREST_EXACT)
    rgb = tv_tensors.Image(torch.from_numpy(np.array(frame.rgb)).permute(2, 0, 1))
    rgb = TF.resized_crop(rgb, c.top, c.left, c.height, c.width, list(size),
                          interpolation=v2.InterpolationMode.BILINEAR, antialias=True)
    if c.flip:
        stack, rgb = TF.horizontal_flip(stack), TF.horizontal_flip(rgb)
    stack = stack.numpy()
    labels = normals = None
    if frame.labels is not None:
        labels = stack[2].astype(np.int32)
    if frame.normals is not None:
        normals = np.ascontiguousarray(stack[-3:].transpose(1, 2, 0))
        if c.flip:
            normals[..., 0] *= -1.0
    return RGBDFrame(
        rgb=rgb.as_subclass(Tensor).permute(1, 2, 0).numpy(), depth=stack[0], valid=stack[1] > 0.5,
        camera=_crop_camera(frame.camera, crop, size), labels=labels, normals=normals, name=frame.name,
        classes=frame.classes,
    )


# ------------------------------------------------------------------------------ sample pools


@dataclass
class ScenePool:
    """One scene's samples in metric camera coordinates, drawn once by `make_samples`.

    ``surface`` (M, 3) observed surface points, ``pixels`` (M, 2) their (row v, column u) in the
    scene's frame, ``free`` (F, 3) free-space points, ``free_labels`` (F,) their depth-test labels;
    ``camera`` the scene frame's intrinsics."""

    surface: Tensor
    pixels: Tensor
    free: Tensor
    free_labels: Tensor
    camera: Camera

    def to_dict(self) -> dict[str, Any]:
        return {"surface": self.surface, "pixels": self.pixels, "free": self.free,
                "free_labels": self.free_labels, "camera": self.camera.to_dict()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ScenePool:
        return cls(d["surface"], d["pixels"], d["free"], d["free_labels"], Camera.from_dict(d["camera"]))


def scene_pool(frame: RGBDFrame, n_surface: int = 4096, n_free: int = 8192, seed: int = 0,
               epsilon: float = 0.02) -> ScenePool:
    """Up to ``n_surface`` surface points and ``n_free`` free-space samples of ``frame``, drawn by
    `make_samples` (2·n_free candidates, of which those projecting onto valid pixels survive) and
    mapped back to metres."""
    s = make_samples(frame, epsilon=epsilon, n_free=2 * n_free, seed=seed)
    gen = torch.Generator().manual_seed(int(seed))
    m = s.surface.shape[0]
    keep = torch.randperm(m, generator=gen)[:n_surface].sort().values
    free = (s.kind == KIND_FREE).nonzero()[:, 0]
    free = free[torch.randperm(len(free), generator=gen)[:n_free].sort().values]
    to_metric = s.normalisation.to_metric
    return ScenePool(surface=to_metric(s.surface[keep]).float(), pixels=s.pixels[keep],
                     free=to_metric(s.points[free]).float(), free_labels=s.labels[free],
                     camera=frame.camera)


def _pick(n_have: int, n_want: int, generator: torch.Generator) -> Tensor:
    """n_want indices into range(n_have): without replacement when possible, else with."""
    if n_have >= n_want:
        return torch.randperm(n_have, generator=generator)[:n_want]
    return torch.randint(n_have, (n_want,), generator=generator)


def view_samples(pool: ScenePool, view: RGBDFrame, crop: Crop, n_surface: int, n_free: int,
                 generator: torch.Generator, epsilon: float = 0.02, pad: float = 0.05) -> Samples:
    """`Samples` of the augmented ``view`` = `augment_frame(scene, crop)` from the scene's pool:
    n_surface inside + n_surface outside samples (ε along the ray, as `make_samples`) and n_free
    free-space samples inside the view's `free_space_box`, in the view's own normalisation."""
    cam = pool.camera
    v, u = pool.pixels[:, 0], pool.pixels[:, 1]
    in_surf = ((v >= crop.top) & (v < crop.top + crop.height) & (u >= crop.left)
               & (u < crop.left + crop.width)).nonzero()[:, 0]
    q = pool.free
    pu = torch.round(q[:, 0] * (cam.fx / q[:, 2]) + cam.cx)
    pv = torch.round(q[:, 1] * (cam.fy / q[:, 2]) + cam.cy)
    in_free = ((pv >= crop.top) & (pv < crop.top + crop.height) & (pu >= crop.left)
               & (pu < crop.left + crop.width))

    norm = normalise(point_cloud(view)[0])
    mirror = torch.tensor([-1.0 if crop.flip else 1.0, 1.0, 1.0])
    surf_m = pool.surface[in_surf] * mirror
    surf = norm.to_normalised(surf_m)
    qn = norm.to_normalised(pool.free * mirror)
    lo, hi = free_space_box(surf, norm, pad)  # the box make_samples draws in, near plane included
    in_free &= ((qn >= lo) & (qn <= hi)).all(1)
    in_free = in_free.nonzero()[:, 0]
    if len(in_surf) == 0 or len(in_free) == 0:
        raise ValueError(f"crop {crop} keeps no samples of the scene")
    si = _pick(len(in_surf), n_surface, generator)
    fi = _pick(len(in_free), n_free, generator)
    surf, ray = surf[si], surf_m[si] / surf_m[si].norm(dim=1, keepdim=True)
    points = torch.cat((surf + epsilon * ray, surf - epsilon * ray, qn[in_free[fi]]), 0).float()
    labels = torch.cat((torch.ones(n_surface), torch.zeros(n_surface), pool.free_labels[in_free[fi]]))
    kind = torch.cat((torch.full((n_surface,), KIND_INSIDE), torch.full((n_surface,), KIND_OUTSIDE),
                      torch.full((n_free,), KIND_FREE)))
    return Samples(points=points, labels=labels.float(), kind=kind, surface=surf.float(), normalisation=norm,
                   camera=view.camera, frame_shape=(view.height, view.width), epsilon=float(epsilon))


# ------------------------------------------------------------------------------ scene sets


@dataclass
class SceneSet:
    """Training or validation scenes at the training size with their metric sample pools.

    `view` turns scene i into one training example: an augmented frame's network input (4, H, W)
    and its `Samples` (n_surface inside + n_surface outside + n_free free-space samples)."""

    frames: list[RGBDFrame]
    pools: list[ScenePool]
    names: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.frames)

    def view(self, i: int, generator: torch.Generator, n_surface: int, n_free: int, augment: bool = True,
             scale: tuple[float, float] = (0.8, 1.0), epsilon: float = 0.02) -> tuple[Tensor, Samples]:
        frame = self.frames[i]
        crop = (random_crop(frame.height, frame.width, generator, scale) if augment
                else Crop.identity(frame.height, frame.width))
        view = augment_frame(frame, crop) if augment else frame
        s = view_samples(self.pools[i], view, crop, n_surface, n_free, generator, epsilon)
        return prepare_input(view, s.normalisation), s

    def to_dict(self) -> dict[str, Any]:
        return {"names": self.names, "pools": [p.to_dict() for p in self.pools],
                "frames": [{"rgb": torch.tensor(f.rgb), "depth": torch.tensor(f.depth),
                            "valid": torch.tensor(f.valid), "camera": f.camera.to_dict()}
                           for f in self.frames]}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SceneSet:
        frames = [RGBDFrame(f["rgb"].numpy(), f["depth"].numpy(), f["valid"].numpy(),
                            Camera.from_dict(f["camera"]), name=n) for f, n in zip(d["frames"], d["names"],
                                                                                    strict=True)]
        return cls(frames, [ScenePool.from_dict(p) for p in d["pools"]], list(d["names"]))


def _source_frames(source: str, n: int, size: tuple[int, int], split: str, nyu_mat: str | None,
                   nyu_splits: str | None, progress: bool) -> list[RGBDFrame]:
    """The first ``n`` frames of a source at ``size`` = (H, W).

    ``source="rooms"``: synthetic rooms of `csglab.synth` (stream "train" for training, "val" for
    validation: never a data_samples room), rendered into the cache by `synth.generate_rooms`.
    ``source="nyu"``: NYUv2's labelled .mat; training takes the official train split (or, without
    ``nyu_splits``, frames 0..), validation the test split (or the file's last frames)."""
    h, w = size
    if source == "rooms":
        from csglab import synth

        stream = "train" if split == "train" else "val"
        root = synth.generate_rooms(n, stream=stream, width=w, height=h, progress=progress)
        return [load_frame_dir(root / f"room_{i:06d}") for i in range(n)]
    if source == "nyu":
        if nyu_mat is None:
            raise ValueError("source 'nyu' needs the path of nyu_depth_v2_labeled.mat (nyu_mat=...)")
        import h5py

        if nyu_splits is not None:
            idx = nyu_split("train" if split == "train" else "test", nyu_splits)
        else:
            with h5py.File(nyu_mat, "r") as f:
                total = int(f["images"].shape[0])
            idx = np.arange(total) if split == "train" else np.arange(total)[::-1]
        if len(idx) < n:
            raise ValueError(f"NYUv2 {split} has {len(idx)} frames, {n} asked for")
        return [load_nyu_mat(nyu_mat, int(i)).resized(w, h) for i in idx[:n]]
    raise ValueError(f"source must be 'rooms' or 'nyu', got {source!r}")


def load_scene_set(n: int, size: tuple[int, int] = (120, 160), split: str = "train", source: str = "rooms",
                   pool_surface: int = 4096, pool_free: int = 8192, seed: int = 0, epsilon: float = 0.02,
                   nyu_mat: str | None = None, nyu_splits: str | None = None, cache: bool = True,
                   progress: bool = False) -> SceneSet:
    """``n`` scenes of ``source`` at ``size`` with their sample pools (`scene_pool`, seed + i).

    The result is cached in ``cache_dir()/train_sets`` (env ``CSGLAB_CACHE``) under a key of every
    argument, so a second run loads it instead of re-drawing the samples."""
    if not isinstance(n, int) or n < 1:
        raise ValueError(f"the number of scenes must be a positive integer, got {n!r}")
    if split not in ("train", "val"):
        raise ValueError(f"split must be 'train' or 'val', got {split!r}")
    import csglab.sampling  # the key covers the sampling code: a change there rebuilds the cache

    code = hashlib.sha1(Path(csglab.sampling.__file__).read_bytes()).hexdigest()[:12]
    key = json.dumps({"v": 1, "code": code, "n": n, "size": list(size), "split": split, "source": source,
                      "pool": [pool_surface, pool_free], "seed": seed, "eps": epsilon,
                      "nyu": [str(nyu_mat), str(nyu_splits)]}, sort_keys=True)
    digest = hashlib.sha1(key.encode()).hexdigest()[:12]
    path = cache_dir() / "train_sets" / f"{source}_{split}_{n}_{digest}.pt"
    if cache and path.is_file():
        try:
            return SceneSet.from_dict(torch.load(path, weights_only=True))
        except Exception:  # a stale or broken cache entry: rebuild it
            path.unlink(missing_ok=True)
    frames = _source_frames(source, n, size, split, nyu_mat, nyu_splits, progress)
    base = seed * 1_000_003 + (0 if split == "train" else 500_000)
    pools = [scene_pool(f, pool_surface, pool_free, base + i, epsilon) for i, f in enumerate(frames)]
    out = SceneSet(frames, pools, [f.name or f"{source}_{i}" for i, f in enumerate(frames)])
    if cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp:
            torch.save(out.to_dict(), tmp)
    return out


# ------------------------------------------------------------------------------ training


@dataclass
class TrainConfig:
    """Everything that defines a training run (stored in its checkpoints).

    Paper: AdamW lr 2e-4, batch 96, 20000 steps at 240×320, mixed precision, flip / scale / crop.
    The kit's defaults fit a laptop: 256 rooms at 120×160, batch 32. Per image and step,
    ``n_surface`` inside + ``n_surface`` outside + ``n_free`` free-space samples feed the losses."""

    k_total: int = 12
    k_neg: int = 4
    faces: int = 6
    mode: str | None = None
    scenes: int = 256
    size: tuple[int, int] = (120, 160)
    steps: int = 1000
    batch: int = 32
    lr: float = 2e-4
    weight_decay: float = 0.01
    seed: int = 0
    source: str = "rooms"
    nyu_mat: str | None = None
    nyu_splits: str | None = None
    n_surface: int = 512
    n_free: int = 2048
    pool_surface: int = 4096
    pool_free: int = 8192
    epsilon: float = 0.02
    augment: bool = True
    crop_scale: tuple[float, float] = (0.8, 1.0)
    val_scenes: int = 16
    val_every: int = 50
    checkpoint_every: int = 200
    amp: bool = True
    minutes: float | None = None
    template_steps: int = 200
    template_rooms: int = 1

    def __post_init__(self) -> None:
        self.size = (int(self.size[0]), int(self.size[1]))
        self.crop_scale = (float(self.crop_scale[0]), float(self.crop_scale[1]))
        self.mode = default_mode(self.faces) if self.mode is None else self.mode
        Primitives.random(self.k_total, self.k_neg, self.faces, mode=self.mode)  # validates the counts
        check_input_size(*self.size)
        for name in ("scenes", "steps", "batch", "n_surface", "n_free", "val_every", "checkpoint_every"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        if not isinstance(self.template_rooms, int) or self.template_rooms < 1:
            raise ValueError(f"template_rooms must be a positive integer, got {self.template_rooms!r}")
        if not isinstance(self.template_steps, int) or self.template_steps < 0:
            raise ValueError(f"template_steps must be an integer ≥ 0, got {self.template_steps!r}")
        if not isinstance(self.val_scenes, int) or self.val_scenes < 0:
            raise ValueError(f"val_scenes must be an integer ≥ 0, got {self.val_scenes!r}")
        if not self.lr > 0:
            raise ValueError(f"lr must be > 0, got {self.lr}")
        if self.minutes is not None and not self.minutes > 0:
            raise ValueError(f"minutes must be > 0, got {self.minutes}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["size"], d["crop_scale"] = list(self.size), list(self.crop_scale)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        known = set(cls.__dataclass_fields__)
        return cls(**{k: (tuple(v) if k in ("size", "crop_scale") else v)
                      for k, v in d.items() if k in known})

    # what must agree between a checkpoint and a run resuming it
    _SAME_ON_RESUME = ("k_total", "k_neg", "faces", "mode", "scenes", "size", "batch", "seed", "source",
                       "nyu_mat", "nyu_splits", "n_surface", "n_free", "pool_surface", "pool_free", "epsilon",
                       "augment", "crop_scale", "val_scenes")


@dataclass
class TrainResult:
    """A finished (or time-limited) run: the model (eval mode), its checkpoint, the history
    (``train``: per step {step, loss, seconds}; ``val``: {step, loss, terms} every val_every steps)."""

    model: PrimitiveNet
    checkpoint: Path
    history: dict[str, list[dict[str, float]]]
    config: TrainConfig
    steps_done: int
    seconds: float
    images_per_second: float


def pick_device(device: str | torch.device | None = None) -> torch.device:
    """CUDA when present (else CPU), or the given device."""
    if device is not None:
        return torch.device(device)
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def _autocast(device: torch.device, enabled: bool) -> tuple[Any, bool]:
    """Mixed precision: bf16 autocast on CPU and on CUDA with bf16, fp16 (+ grad scaling) otherwise.
    Returns (context, uses_fp16)."""
    if device.type == "cuda" and not torch.cuda.is_bf16_supported():
        return torch.autocast("cuda", dtype=torch.float16, enabled=enabled), enabled
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=enabled), False


def make_batch(scenes: SceneSet, index: list[int], generator: torch.Generator, config: TrainConfig,
               augment: bool) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """(inputs (B, 4, H, W), points (B, N, 3), labels (B, N), kind (B, N)) for scenes ``index``."""
    views = [scenes.view(i, generator, config.n_surface, config.n_free, augment, config.crop_scale,
                         config.epsilon) for i in index]
    x = torch.stack([v[0] for v in views])
    return (x, torch.stack([v[1].points for v in views]), torch.stack([v[1].labels for v in views]),
            torch.stack([v[1].kind for v in views]))


def batch_loss(model: PrimitiveNet, batch: tuple[Tensor, ...], device: torch.device, amp: bool,
               weights: LossWeights | None = None) -> dict[str, Tensor]:
    """The paper's losses (`csglab.losses.loss_terms`, the same as polishing) of the network's
    prediction on a batch, averaged over the images. The encoder runs under mixed precision, the
    decoder, the decoding and the losses in float32."""
    x, points, labels, kind = (t.to(device) for t in batch)
    ctx, _ = _autocast(device, amp)
    with ctx:
        flat = model(x)
    terms = loss_terms(model.decode(flat.float()), points, labels, kind, weights=weights)
    return {k: v.mean() for k, v in terms.items()}


def validate(model: PrimitiveNet, batches: list[tuple[Tensor, ...]], device: torch.device,
             amp: bool) -> dict[str, float]:
    """Mean loss terms of the model (eval mode) over fixed validation batches."""
    was = model.training
    model.eval()
    sums: dict[str, float] = {}
    with torch.no_grad():
        for b in batches:
            for k, v in batch_loss(model, b, device, amp).items():
                sums[k] = sums.get(k, 0.0) + float(v) * len(b[0])
    model.train(was)
    n = sum(len(b[0]) for b in batches)
    return {k: v / n for k, v in sums.items()}


CHECKPOINT_NAME = "checkpoint.pt"


def _optimizer(model: PrimitiveNet, config: TrainConfig) -> torch.optim.Optimizer:
    """AdamW (paper: lr 2e-4), the fused kernel (one pass over all parameters: ~2x faster on CPU)."""
    return torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay, fused=True)


def template_start(scenes: SceneSet, config: TrainConfig) -> Primitives:
    """The network's start before training: a random start polished for ``config.template_steps``
    steps on the pooled samples of the first ``config.template_rooms`` training scenes (each in its
    own normalisation, all about the unit cube; 100k free samples in all), so that the untrained
    network already predicts a typical room's decomposition (floor, walls, a few blocks) and
    training learns how each image departs from it, instead of first moving K random boxes into a
    room's layout."""
    from csglab.fit import polish, random_start

    frames = scenes.frames[:config.template_rooms]
    parts = [make_samples(f, n_free=100_000 // len(frames), seed=config.seed + i)
             for i, f in enumerate(frames)]
    pooled = replace(parts[0], **{k: torch.cat([getattr(q, k) for q in parts])
                                  for k in ("points", "labels", "kind")})
    start = random_start(config.k_total, config.k_neg, config.faces, seed=config.seed, samples=pooled,
                         mode=config.mode)
    return polish(start, pooled, steps=config.template_steps, seed=config.seed, progress=False).primitives


def train(config: TrainConfig, out_dir: str | os.PathLike, *, force: bool = False, resume: bool = False,
          progress: bool = True, device: str | torch.device | None = None,
          scenes: SceneSet | None = None, val: SceneSet | None = None) -> TrainResult:
    """Train a `PrimitiveNet` on ``config`` and write ``out_dir/checkpoint.pt``.

    A fresh model first starts from `template_start` (``config.template_steps`` > 0; 0 keeps the
    random spread of `PrimitiveNet`). Each step draws ``batch`` scenes (uniformly, with the run's
    generator), augments them (random crop of side scale ``crop_scale`` resized back, and a
    left-right flip), builds their samples from the scene pools (`view_samples`) and takes one AdamW
    step on the mean of the paper's losses (`batch_loss`). Every ``val_every`` steps the loss on the
    held-out scenes (un-augmented, fixed samples) is recorded; every ``checkpoint_every`` steps and at
    the end a checkpoint is written atomically. With ``config.minutes`` the run stops (and
    checkpoints) once that wall time (the template's descent included) is spent.

    ``resume`` continues ``out_dir/checkpoint.pt`` (same data and model config; ``steps`` and
    ``minutes`` may change) exactly where it stopped; without ``resume`` or ``force`` an existing
    checkpoint is an error. Deterministic per ``config.seed`` (on one device and thread count).
    ``scenes`` / ``val`` pass already loaded scene sets (otherwise `load_scene_set`)."""
    from tqdm.auto import tqdm

    out = Path(out_dir)
    path = out / CHECKPOINT_NAME
    if path.exists() and not (force or resume):
        raise ValueError(f"{path} already exists; pass force=True (CLI: --force) to overwrite it or "
                         "resume=True (CLI: --resume) to continue it")
    dev = pick_device(device)
    gen = torch.Generator().manual_seed(config.seed + 1)
    history: dict[str, list[dict[str, float]]] = {"train": [], "val": []}
    step, spent, ckpt = 0, 0.0, None
    if resume and path.exists():
        model, ckpt = load_checkpoint(path, config.k_total, config.k_neg, config.faces)
        old = TrainConfig.from_dict(ckpt["config"])
        diff = [k for k in TrainConfig._SAME_ON_RESUME if getattr(old, k) != getattr(config, k)]
        if diff:
            raise ValueError(f"cannot resume {path}: the config differs in {diff} "
                             f"(checkpoint: {[getattr(old, k) for k in diff]})")
        gen.set_state(ckpt["generator"])
        step, history, spent = int(ckpt["step"]), ckpt["history"], float(ckpt.get("seconds", 0.0))
    else:
        model = PrimitiveNet(config.k_total, config.k_neg, config.faces, config.mode, seed=config.seed)
    model.to(dev).train()
    opt = _optimizer(model, config)
    if ckpt is not None:
        opt.load_state_dict(ckpt["optimizer"])
    if scenes is None:
        scenes = load_scene_set(config.scenes, config.size, "train", config.source, config.pool_surface,
                                config.pool_free, config.seed, config.epsilon, config.nyu_mat,
                                config.nyu_splits, progress=progress)
    if val is None and config.val_scenes:
        val = load_scene_set(config.val_scenes, config.size, "val", config.source, config.pool_surface,
                             config.pool_free, config.seed, config.epsilon, config.nyu_mat,
                             config.nyu_splits, progress=progress)
    start = time.perf_counter()  # the time limit counts the template's descent too
    if ckpt is None and config.template_steps:
        model.set_start(template_start(scenes, config).to(dev))
    val_gen = torch.Generator().manual_seed(config.seed + 2)
    val_batches = [] if val is None else [
        make_batch(val, list(range(i, min(i + config.batch, len(val)))), val_gen, config, augment=False)
        for i in range(0, len(val), config.batch)]
    _, fp16 = _autocast(dev, config.amp)
    scaler = torch.amp.GradScaler(dev.type, enabled=fp16)

    def save() -> None:
        save_checkpoint(path, model, config.to_dict(), force=True, optimizer=opt.state_dict(),
                        generator=gen.get_state(), step=step, history=history, seconds=spent)

    t_run, images = 0.0, 0
    # with a time limit the step count is only a cap: no total, so no bogus remaining-time estimate
    bar = tqdm(total=None if config.minutes is not None else config.steps, initial=step, desc="train",
               disable=not progress)
    try:
        while step < config.steps:
            t0 = time.perf_counter()
            index = torch.randint(len(scenes), (config.batch,), generator=gen).tolist()
            batch = make_batch(scenes, index, gen, config, augment=config.augment)
            terms = batch_loss(model, batch, dev, config.amp)
            loss = terms["total"]
            value = float(loss.detach())
            if not np.isfinite(value):
                raise ValueError(f"train: the loss became NaN/inf at step {step}")
            opt.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            scaler.step(opt)
            scaler.update()
            step += 1
            dt = time.perf_counter() - t0
            t_run, images = t_run + dt, images + config.batch
            spent += dt
            history["train"].append({"step": step, "loss": value, "seconds": spent})
            bar.set_postfix(loss=f"{value:.4f}", refresh=False)
            bar.update(1)
            out_of_time = config.minutes is not None and time.perf_counter() - start >= 60 * config.minutes
            last = step == config.steps or out_of_time
            if val_batches and (step % config.val_every == 0 or last):
                v = validate(model, val_batches, dev, config.amp)
                history["val"].append({"step": step, "loss": v["total"], "terms": v})
                bar.set_postfix(loss=f"{value:.4f}", val=f"{v['total']:.4f}", refresh=False)
            if step % config.checkpoint_every == 0 or last:
                save()
            if out_of_time:
                break
        if step == 0 or not path.exists():
            save()
    finally:
        bar.close()
    model.eval()
    return TrainResult(model, path, history, config, step, time.perf_counter() - start,
                       images / t_run if t_run else 0.0)


# ------------------------------------------------------------------------------ network start


def load_model(checkpoint: str | os.PathLike, k_total: int | None = None, k_neg: int | None = None,
               faces: int | None = None, device: str | torch.device | None = None,
               ) -> tuple[PrimitiveNet, TrainConfig]:
    """A trained model (eval mode, on ``device``, default CUDA when present) and its training config."""
    model, ckpt = load_checkpoint(checkpoint, k_total, k_neg, faces, map_location="cpu")
    return model.to(pick_device(device)), TrainConfig.from_dict(ckpt["config"])


def predict_start(model: PrimitiveNet | str | os.PathLike, frame: RGBDFrame,
                  size: tuple[int, int] | None = None) -> Primitives:
    """The network's primitives for ``frame``, in the frame's normalisation (the one of
    ``make_samples(frame)``), ready for `csglab.fit.polish` and `csglab.render.render`.

    ``model`` is a `PrimitiveNet` or a checkpoint path. The network sees the frame resized to
    ``size`` = (H, W) (default: the checkpoint's training size, or the frame's own size), with the
    depth channel in the full frame's normalisation. Deterministic: float32, eval mode."""
    if not isinstance(model, PrimitiveNet):
        model, cfg = load_model(model)
        size = cfg.size if size is None else size
    size = (frame.height, frame.width) if size is None else (int(size[0]), int(size[1]))
    check_input_size(*size)
    norm = normalise(point_cloud(frame)[0])
    view = frame if size == (frame.height, frame.width) else frame.resized(size[1], size[0])
    dev = next(model.parameters()).device
    was = model.training
    model.eval()
    with torch.no_grad():
        prims = model.predict(prepare_input(view, norm).to(dev))
    model.train(was)
    return prims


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
    from tqdm.auto import tqdm

    from csglab.fit import polish, random_start
    from csglab.metrics import absrel
    from csglab.render import render

    if not isinstance(model, PrimitiveNet):
        model, cfg = load_model(model)
        size = cfg.size if size is None else size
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


def polish_and_score(start: Primitives, frame: RGBDFrame, samples: Samples, steps: int, seed: int = 0
                     ) -> tuple[Primitives, float]:
    """Polish ``start`` for ``steps`` steps (a complete schedule; 0 = no polishing) and return the
    primitives and their depth AbsRel on ``frame``."""
    from csglab.fit import polish
    from csglab.metrics import absrel
    from csglab.render import render

    p = start if steps == 0 else polish(start, samples, steps=steps, seed=seed, progress=False).primitives
    return p, absrel(frame, render(p, frame.camera, normalisation=samples.normalisation))


# ------------------------------------------------------------------------------ CLI


def add_train_arguments(parser: Any) -> None:
    """The options of ``python -m csglab train`` (an argparse parser or subparser)."""
    p = parser
    p.add_argument("--k-total", type=int, required=True, help="primitives in total (K_total)")
    p.add_argument("--k-neg", type=int, default=0, help="negative primitives among them (K−)")
    p.add_argument("--faces", type=int, default=6, help="faces per primitive (6: parallelepipeds)")
    p.add_argument("--scenes", type=int, default=256, help="training scenes")
    p.add_argument("--size", default="120x160",
                   help="training image size HxW, height first as in the paper's 240x320 (default 120x160)")
    p.add_argument("--steps", type=int, default=1000, help="training steps (the paper: 20000)")
    p.add_argument("--batch", type=int, default=32, help="images per step (the paper: 96)")
    p.add_argument("--lr", type=float, default=2e-4, help="AdamW learning rate")
    p.add_argument("--minutes", type=float, default=None, help="stop (and checkpoint) after this wall time")
    p.add_argument("--val-scenes", type=int, default=16, help="held-out validation scenes")
    p.add_argument("--val-every", type=int, default=50, help="validate every N steps")
    p.add_argument("--checkpoint-every", type=int, default=200, help="checkpoint every N steps")
    p.add_argument("--nyu-mat", default=None, help="train on NYUv2's nyu_depth_v2_labeled.mat instead")
    p.add_argument("--nyu-splits", default=None, help="NYUv2 splits.mat (train / test split)")
    p.add_argument("--no-augment", action="store_true", help="no random flip / scale / crop")
    p.add_argument("--template-steps", type=int, default=TrainConfig.template_steps,
                   help="descent steps of the template the untrained network predicts (0: a random spread)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default=None, help="cpu or cuda (default: cuda when present)")
    p.add_argument("--threads", type=int, default=None,
                   help="CPU threads for torch (default: torch's; 1 is much faster on a busy shared machine)")
    p.add_argument("--out", required=True, help="output folder (checkpoint.pt, train.json)")
    p.add_argument("--force", action="store_true", help="overwrite an existing checkpoint")
    p.add_argument("--resume", action="store_true", help="continue the checkpoint in --out")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run_train(args: Any) -> dict[str, Any]:
    """``python -m csglab train``: train, write ``out/checkpoint.pt`` and ``out/train.json`` (a summary:
    steps, minutes, images/s, last training loss, validation history); returns the summary."""
    if args.threads is not None:
        if args.threads < 1:
            raise ValueError(f"--threads must be ≥ 1, got {args.threads}")
        torch.set_num_threads(args.threads)
    cfg = TrainConfig(k_total=args.k_total, k_neg=args.k_neg, faces=args.faces, scenes=args.scenes,
                      size=parse_size(args.size), steps=args.steps, batch=args.batch, lr=args.lr,
                      seed=args.seed, source="nyu" if args.nyu_mat else "rooms", nyu_mat=args.nyu_mat,
                      nyu_splits=args.nyu_splits, augment=not args.no_augment, val_scenes=args.val_scenes,
                      val_every=args.val_every, checkpoint_every=args.checkpoint_every, minutes=args.minutes,
                      template_steps=args.template_steps)
    r = train(cfg, args.out, force=args.force, resume=args.resume, progress=not args.quiet,
              device=args.device)
    summary = {"checkpoint": str(r.checkpoint), "steps": r.steps_done, "minutes": r.seconds / 60,
               "images_per_second": r.images_per_second,
               "train_loss": r.history["train"][-1]["loss"] if r.history["train"] else None,
               "val": [{"step": v["step"], "loss": v["loss"]} for v in r.history["val"]],
               "config": cfg.to_dict()}
    write_bytes(Path(args.out, "train.json"), (json.dumps(summary, indent=2) + "\n").encode())
    return summary


def add_checkpoint_argument(parser: Any) -> None:
    """``fit --checkpoint PATH``: start from the network's prediction instead of a random start."""
    parser.add_argument("--checkpoint", default=None,
                        help="a `csglab train` checkpoint: polish the network's prediction")


def network_start(checkpoint: str | os.PathLike, frame: RGBDFrame, k_total: int | None = None,
                  k_neg: int | None = None, faces: int | None = None) -> tuple[Primitives, dict[str, Any]]:
    """For ``fit --checkpoint``: the network's primitives for ``frame`` (checked against the asked
    (k_total, k_neg, faces) where given) and the metrics of this unpolished prediction
    (`csglab.metrics.score`, keys prefixed by nothing; the caller stores them under ``"unpolished"``)."""
    from csglab.metrics import score

    model, cfg = load_model(checkpoint, k_total, k_neg, faces, device="cpu")
    prims = predict_start(model, frame, cfg.size)
    metrics, _ = score(prims, frame, normalise(point_cloud(frame)[0]))
    return prims, metrics


def cli_train(args: Any) -> int:
    """The ``train`` subcommand of `csglab.cli`: `run_train`, then a one-line summary; exit status 0."""
    s = run_train(args)
    val = f", val loss {s['val'][-1]['loss']:.4f}" if s["val"] else ""
    print(f"{s['steps']} steps in {s['minutes']:.1f} min ({s['images_per_second']:.1f} images/s), "
          f"train loss {s['train_loss']:.4f}{val} → {s['checkpoint']}")
    return 0
