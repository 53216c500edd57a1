import os

import pytest
import torch

from csglab import Primitives


@pytest.fixture
def cube_minus_cube() -> Primitives:
    """C = [−0.5, 0.5]³ (positive) minus C′ = C + (0.5, 0.5, 0.5) (negative)."""
    return Primitives.cuboid([0, 0, 0], [1, 1, 1]) - Primitives.cuboid([0.5, 0.5, 0.5], [1, 1, 1])


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """A private CSGLAB_CACHE for one test module's generated rooms and scene sets."""
    path = tmp_path_factory.mktemp("cache")
    old = os.environ.get("CSGLAB_CACHE")
    os.environ["CSGLAB_CACHE"] = str(path)
    yield path
    if old is None:
        del os.environ["CSGLAB_CACHE"]
    else:
        os.environ["CSGLAB_CACHE"] = old
