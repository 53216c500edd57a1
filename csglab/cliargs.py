"""Option types of the command line (`csglab.cli`, `csglab.evaluate`): each turns one option's text into a
value or refuses it with one line naming the option, before any work is done or any folder is made."""

from __future__ import annotations

import argparse
from pathlib import Path

EXIT_USAGE = 2
MAX_SEED = 2 ** 63 - 1
"""Seeds are 0 ≤ seed ≤ 2⁶³ − 1: what numpy's and torch's generators both take."""


class Parser(argparse.ArgumentParser):
    """argparse, with errors as one line on stderr (``csglab fit: error: …``) and exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {' '.join(message.split())}\n")


def _refused(e: ValueError) -> argparse.ArgumentTypeError:
    return argparse.ArgumentTypeError(str(e))


def size(text: str) -> tuple[int, int]:
    """``--size HxW``, height first (`csglab.data.parse_size`)."""
    from csglab.data import parse_size

    try:
        return parse_size(text)
    except ValueError as e:
        raise _refused(e) from None


def device(text: str) -> str:
    """``--device``: a torch device this machine has (`csglab.net.pick_device`)."""
    from csglab.net import pick_device

    try:
        pick_device(text)
    except ValueError as e:
        raise _refused(e) from None
    return text


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def positive(text: str) -> int:
    v = _integer(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {v}")
    return v


def non_negative(text: str) -> int:
    v = _integer(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be ≥ 0, got {v}")
    return v


def seed(text: str) -> int:
    """``--seed``: an integer in 0..2⁶³ − 1 (`MAX_SEED`)."""
    v = _integer(text)
    if not 0 <= v <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"must be an integer in 0..2**63-1, got {v}")
    return v


def threads(text: str) -> int:
    """``--threads``: 1..4096 CPU threads for torch."""
    v = positive(text)
    if v > 4096:
        raise argparse.ArgumentTypeError(f"must be in 1..4096, got {v}")
    return v


def configs(text: str):
    """``--configs``: ``K:N`` items, ``paper`` or ``pos`` (`csglab.ensemble.parse_configs`)."""
    from csglab.ensemble import parse_configs

    try:
        return parse_configs(text)
    except ValueError as e:
        raise _refused(e) from None


def out_folder(text: str) -> Path:
    """``--out DIR``: not empty, not a file, not under a file, and writable where it would be made."""
    import os

    if not text.strip():
        raise argparse.ArgumentTypeError("must name a folder, got an empty string")
    path = Path(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{path} exists and is not a folder")
    parent = path.parent  # where a result's staging folder goes, or the first folder to be made
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise argparse.ArgumentTypeError(f"{path} lies under {parent}, which is a file, not a folder")
    for folder in (parent, path) if path.exists() else (parent,):
        if not os.access(folder, os.W_OK | os.X_OK):
            raise argparse.ArgumentTypeError(f"{folder} is not writable, so {path} cannot be written")
    return path


def zoo(value: str | None) -> Path | None:
    """``--zoo``: 'none' → random starts; unset → the shipped pretrained zoo (random where it is missing);
    a path → itself, checked (one line naming it when missing, corrupt or foreign)."""
    from csglab.zoonet import load_zoo, pretrained_path

    if value is not None and value.lower() == "none":
        return None
    path = pretrained_path() if value is None else Path(value)
    if value is None and not path.is_file():
        return None
    if not path.exists():
        raise ValueError(f"--zoo {path} does not exist")
    if path.is_file():
        load_zoo(path)  # ValueError naming the file when it is not a zoo
    return path


def positive_float(text: str) -> float:
    """A finite number > 0 (``--lr``, ``--minutes``): ``inf`` and ``nan`` are refused."""
    import math

    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(v) and v > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return v


def existing_file(text: str) -> Path:
    """A path to a file that exists (not a folder)."""
    path = Path(text)
    if not path.exists():
        raise argparse.ArgumentTypeError(f"{path} does not exist")
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"{path} is a folder, not a file")
    return path


def program_name(argv: list[str]) -> str:
    """``csglab COMMAND`` for messages, from the first argument that is not an option (before parsing)."""
    command = next((a for a in argv if not a.startswith("-")), None)
    return f"csglab {command}" if command else "csglab"
