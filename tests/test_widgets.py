import ipywidgets
import matplotlib
import numpy as np
import pytest

from csglab import view3d, widgets

matplotlib.use("Agg")


def test_corner_profile_shows_delta():
    soft, sharp = widgets.corner_profile(100.0), widgets.corner_profile(300.0)
    assert np.all(soft["phi"] >= soft["max_h"] - 1e-6)
    # on the edge two faces are equally active and the rest far away: Φ − max h = log(2)/δ
    i = np.argmin(np.abs(soft["t"] - 0.5))
    assert abs((soft["phi"] - soft["max_h"])[i] - np.log(2) / 100.0) < 1e-3
    assert sharp["phi"][i] < soft["phi"][i]


def test_smoothing_figure_and_app():
    fig = widgets.smoothing_figure(delta=20.0, sigma=75.0, resolution=40)
    assert len(fig.axes) == 3  # slice, profile and its twin axis
    app = widgets.smoothing_app()
    assert isinstance(app, ipywidgets.interactive)
    names = {getattr(w, "description", "") for w in app.children}
    assert {"δ (sharpness)", "σ (slope)"} <= names
    with pytest.raises(ValueError, match="> 0"):
        widgets.smoothing_figure(delta=0.0)


def test_mesh_image_off_screen(cube_minus_cube):
    img = view3d.primitives_image(cube_minus_cube, resolution=24, size=(100, 120))
    assert img.shape == (100, 120, 3) and img.dtype == np.uint8
    assert img.min() < 200  # something other than the white background was drawn
    img2 = view3d.mesh_image([view3d.M.box_with_hole(), view3d.M.table()], size=(60, 80),
                             colour="red")
    assert img2.shape == (60, 80, 3)


def test_points_image():
    pts = np.random.default_rng(0).uniform(-0.5, 0.5, (200, 3))
    img = view3d.points_image([(pts, np.full((200, 3), 200, np.uint8))], size=(70, 90))
    assert img.shape == (70, 90, 3)
    with pytest.raises(ValueError, match="matching N"):
        view3d.points_image([(pts, np.zeros((3, 3), np.uint8))])
