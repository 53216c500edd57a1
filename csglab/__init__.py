"""csglab: a teaching kit for convex decomposition with ensembling and negative primitives.

``csglab.Primitives`` is imported on first use (PEP 562), so ``python -m csglab`` can answer a Ctrl-C that
arrives while torch is still loading with one line (`csglab.__main__`)."""

from typing import Any

__all__ = ["Primitives"]
__version__ = "0.1.0"


def __getattr__(name: str) -> Any:
    if name == "Primitives":
        from csglab.primitives import Primitives

        return Primitives
    raise AttributeError(f"module 'csglab' has no attribute {name!r}")
