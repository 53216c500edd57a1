"""The two readings of the sample loss a student can toggle (`csglab.losses.loss_weights`) and the
umbrella figure that says why the kit splits (`csglab.viz.umbrella_profile`)."""

import matplotlib
import numpy as np
import pytest

from csglab import viz
from csglab.losses import JOINT, LOSSES, LossWeights, loss_weights

matplotlib.use("Agg")


def test_loss_weights_names_the_two_readings():
    assert LOSSES == ("split", "joint")
    assert loss_weights("split") == LossWeights() and loss_weights("split").split == 1.0
    assert loss_weights("joint") is JOINT and JOINT.split == 0.0
    for bad in ("paper", "", None, 1):
        with pytest.raises(ValueError, match=f"loss must be one of .*got {bad!r}"):
            loss_weights(bad)


def test_umbrella_joint_gives_the_hidden_overgrowth_no_push():
    joint, split = viz.umbrella_profile("joint"), viz.umbrella_profile("split")
    assert joint["loss"] == pytest.approx(split["loss"])  # the same loss value under both readings
    hidden = (joint["x"] > 0.58) & (joint["x"] < 0.75)  # free, covered by the positive and the negative
    assert np.all(joint["o_pos"][hidden] > 0.9) and np.all(joint["o"][hidden] < 0.02)
    assert np.abs(joint["push"][hidden]).max() < 0.1 and abs(joint["d_edge"]) < 1e-3
    assert np.all(split["push"][hidden] < -1.5) and split["d_edge"] > 0.5  # pulled out of the free space
    inside = joint["x"] < 0.45  # occupied and covered: next to no error, next to no push either way
    assert np.abs(joint["push"][inside]).max() < 0.01 and np.abs(split["push"][inside]).max() < 0.01
    fig = viz.umbrella_figure()
    assert len(fig.axes) == 2 and "joint" in fig.axes[0].get_title() and "split" in fig.axes[1].get_title()
    with pytest.raises(ValueError, match="got 'both'"):
        viz.umbrella_profile("both")


def test_every_reading_has_a_plain_name():
    from csglab import negatives

    assert set(negatives.LABELS) == set(negatives.READINGS)
    assert negatives.LABELS[negatives.DEFAULT] == "split (default)"
    assert negatives.LABELS["R0"].startswith("joint")
