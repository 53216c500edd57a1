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
