"""Camera models: projection and unprojection agree, fields of view, spellings, the dict form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stereogrid.geometry import CameraModel, fisheye, model_name, pinhole


def _round_trip(model: CameraModel, step: int = 7):
    uv = model.pixel_grid()[::step, ::step].reshape(-1, 2)
    rays, ok = model.unproject(uv)
    assert ok.mean() > 0.9
    back, ok2 = model.project(rays[ok])
    assert ok2.all()
    np.testing.assert_allclose(back, uv[ok], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(rays[ok], axis=1), 1.0, atol=1e-12)


@pytest.mark.parametrize(
    "model",
    [
        pinhole(64, 48, 60),
        CameraModel(
            752,
            480,
            458.654,
            457.296,
            367.215,
            248.375,
            "radtan",
            (-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05),
        ),
        CameraModel(
            752,
            480,
            366.163,
            365.631,
            380.573,
            225.95,
            "equidistant",
            (-0.020476, -0.007108, 0.002181, -0.001192),
        ),
        CameraModel(
            640,
            480,
            500.0,
            502.0,
            320.0,
            240.0,
            "radtan",
            (-0.1, 0.02, 1e-4, -2e-4, 0.001, 0.05, -0.01, 0.002),
        ),
        fisheye(160, 120, 100, "equidistant"),
        fisheye(160, 120, 120, "polynomial"),
        CameraModel(100, 80, 60.0, 63.0, 50.2, 39.7, "flatfish", (1.0, -1e-4, 2e-7), roll=0.05),
    ],
    ids=[
        "pinhole",
        "radtan_euroc",
        "kb_mynteye",
        "radtan_rational",
        "equidistant_100",
        "polynomial_120",
        "flatfish_roll",
    ],
)
def test_unproject_then_project_returns_the_pixel(model):
    _round_trip(model)


def test_pinhole_and_fisheye_fields_of_view():
    assert pinhole(640, 480, 60).hfov_deg == pytest.approx(60.0, abs=1e-9)
    assert pinhole(640, 480, 60).fx == pytest.approx(320 / math.tan(math.radians(30)))
    for hfov in (60, 90, 120):
        assert fisheye(640, 480, hfov, "equidistant").hfov_deg == pytest.approx(hfov, abs=0.01)
        assert fisheye(640, 480, hfov, "polynomial").hfov_deg == pytest.approx(hfov, abs=1.0)


def test_points_behind_or_beyond_the_lens_are_not_imaged():
    cam = pinhole(64, 48, 60)
    uv, ok = cam.project(np.array([[0, 0, -1.0], [0, 0, 0.0], [1, 0, 1.0], [np.nan, 0, 1]]))
    assert not ok[0] and not ok[1] and ok[2] and not ok[3]
    assert np.isnan(uv[0]).all()
    fe = fisheye(64, 48, 100, "equidistant")
    _, ok = fe.project(
        np.array([[1.0, 0, -0.1]])
    )  # 95 degrees off axis, inside its 100 degree limit
    assert ok[0]
    _, ok = fe.project(np.array([[0.1, 0, -1.0]]))  # 174 degrees: beyond
    assert not ok[0]


def test_bad_models_are_refused_with_a_reason():
    with pytest.raises(ValueError, match="unknown"):
        CameraModel(10, 10, 5, 5, 5, 5, "cubist")
    with pytest.raises(ValueError, match="4 parameters"):
        CameraModel(10, 10, 5, 5, 5, 5, "equidistant", (0.1,))
    with pytest.raises(ValueError, match="positive"):
        CameraModel(10, 10, -5, 5, 5, 5)
    with pytest.raises(ValueError, match="finite"):
        CameraModel(10, 10, 5, 5, np.nan, 5)
    with pytest.raises(ValueError, match="empty"):
        CameraModel(0, 10, 5, 5, 5, 5)
    with pytest.raises(ValueError, match="field of view"):
        pinhole(10, 10, 180)


def test_scaled_model_keeps_pixel_geometry():
    for cam in (pinhole(64, 48, 60), fisheye(64, 48, 110, "polynomial")):
        half = cam.scaled(0.5)
        P = np.array([[0.3, -0.2, 1.0], [0.0, 0.0, 2.0], [-0.5, 0.3, 1.0]])
        a, _ = cam.project(P)
        b, _ = half.project(P)
        np.testing.assert_allclose((b + 0.5) * 2 - 0.5, a, atol=1e-6)


def test_radtan_model_is_opencvs():
    """radtan (4, 5 and 8 coefficients) projects as cv2.projectPoints does."""
    import cv2

    rng = np.random.default_rng(0)
    P = np.column_stack([rng.uniform(-0.5, 0.5, (50, 2)), rng.uniform(1.0, 3.0, 50)])
    for params in (
        (-0.28, 0.07, 2e-4, 2e-5),
        (-0.28, 0.07, 2e-4, 2e-5, 0.01),
        (-0.1, 0.02, 1e-4, -2e-4, 0.001, 0.05, -0.01, 0.002),
    ):
        cam = CameraModel(752, 480, 458.6, 457.3, 367.2, 248.4, "radtan", params)
        uv, ok = cam.project(P)
        want, _ = cv2.projectPoints(P, np.zeros(3), np.zeros(3), cam.K, np.array(params))
        assert ok.all()
        np.testing.assert_allclose(uv, want.reshape(-1, 2), atol=1e-9)


def test_one_name_per_model_and_one_map_for_the_other_spellings():
    for spelling, name in (
        ("radial-tangential", "radtan"),
        ("radial_tangential", "radtan"),
        ("plumb_bob", "radtan"),
        ("Plumb-Bob", "radtan"),
        ("kannala_brandt", "equidistant"),
        ("fisheye", "equidistant"),
        ("none", "pinhole"),
        ("flatfish", "flatfish"),
    ):
        assert model_name(spelling) == name
    with pytest.raises(ValueError, match=r"'omni' is unknown \(known: pinhole, radtan"):
        model_name("omni")
    # the model itself takes its one name only, and says which that is
    with pytest.raises(ValueError, match="it is spelled 'radtan' here"):
        CameraModel(10, 10, 5, 5, 5, 5, "plumb_bob", (0.1, 0, 0, 0))
    with pytest.raises(ValueError, match="4, 5 or 8 parameters, got 6"):
        CameraModel(10, 10, 5, 5, 5, 5, "radtan", (0.1,) * 6)
    with pytest.raises(ValueError, match=r"1\.\.12 parameters, got 0"):
        CameraModel(10, 10, 5, 5, 5, 5, "flatfish")


@pytest.mark.parametrize(
    "model",
    [
        pinhole(64, 48, 60),
        fisheye(640, 480, 100, "equidistant"),
        fisheye(640, 480, 120, "polynomial"),
        CameraModel(100, 80, 60.1, 63.7, 50.2, 39.7, "flatfish", (1.0, -1e-4), roll=0.0517),
        CameraModel(752, 480, 458.654, 457.296, 367.2, 248.3, "radtan", (-0.28, 0.07, 2e-4, 2e-5)),
    ],
)
def test_dict_form_reads_back_to_the_last_bit(model):
    """to_dict stores what the model holds (radians): from_dict gives the same model, exactly,
    also through yaml."""
    import yaml

    d = model.to_dict()
    assert CameraModel.from_dict(d) == model
    assert CameraModel.from_dict(yaml.safe_load(yaml.safe_dump(d))) == model
    assert d["roll_rad"] == model.roll and d["max_angle_rad"] == model.max_angle_rad


def test_dict_form_reads_older_files_and_says_what_is_wrong():
    d = fisheye(64, 48, 100, "equidistant").to_dict()
    old = {k: v for k, v in d.items() if k not in ("roll_rad", "max_angle_rad", "skew")}
    old |= {"model": "kannala-brandt", "roll_deg": 2.0, "max_angle_deg": 95.0}
    m = CameraModel.from_dict(old)
    assert m.model == "equidistant"
    assert m.roll == pytest.approx(math.radians(2.0), abs=1e-15)
    assert m.max_angle_rad == pytest.approx(math.radians(95.0), abs=1e-15)
    folder = {k: v for k, v in d.items() if k != "roll_rad"} | {"roll": 0.25}  # folder rig.yaml
    assert CameraModel.from_dict(folder).roll == 0.25
    with pytest.raises(ValueError, match=r"left: camera is malformed \(KeyError: 'fx'\)"):
        CameraModel.from_dict({k: v for k, v in d.items() if k != "fx"}, "left")
    with pytest.raises(ValueError, match=r"camera is malformed .*'cubist' is unknown"):
        CameraModel.from_dict(d | {"model": "cubist"})
    with pytest.raises(ValueError, match="expected a table of fields"):
        CameraModel.from_dict([1, 2, 3])
