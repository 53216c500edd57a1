"""csglab: a teaching kit for convex decomposition with ensembling and negative primitives."""

from csglab.primitives import Primitives

__all__ = ["Primitives"]
__version__ = "0.1.0"
