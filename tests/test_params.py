"""Parameter, initial-state and gain records: presets and validation."""

import json

import numpy as np
import pytest

from casmm import PARAM_NAMES, Gains, InitialState, RobotParams


def test_paper_preset_matches_table4():
    p = RobotParams.paper()
    assert (p.m_p, p.m_1, p.m_2, p.m_sensor) == (10.57, 1.0, 0.55, 0.0075)
    assert (2 * p.l_1, 2 * p.l_2) == pytest.approx((0.73, 0.405))
    assert (p.d, p.l, p.r_w, p.h_pl, p.h_wcog) == (0.1, 0.17, 0.11, 0.05, 0.1)
    assert p.ee_height_reading == "table5" and p.z_arm == pytest.approx(p.h_wcog)
    assert RobotParams.paper("eq40").z_arm == pytest.approx(p.h_pl + p.h_wcog)
    assert RobotParams.paper("eq40").ee_height_reading == "eq40"


def test_vector_follows_param_names():
    p = RobotParams.paper().replace(m_2=0.7)
    v = p.vector()
    assert v.shape == (len(PARAM_NAMES),)
    assert v[PARAM_NAMES.index("m_2")] == 0.7


@pytest.mark.parametrize("field,value,match", [
    ("m_1", -1.0, "m_1: must be > 0"),
    ("m_sensor", -0.1, "m_sensor: must be >= 0"),
    ("I_2_xx", -1e-3, "I_2_xx: must be >= 0"),
    ("r_w", 0.0, "r_w: must be > 0"),
    ("m_p", float("nan"), "m_p: expected a finite number"),
    ("I_w_yy", 0.006, "must be equal"),
])
def test_bad_params_are_rejected_with_field_name(field, value, match):
    with pytest.raises(ValueError, match=match):
        RobotParams.paper().replace(**{field: value})


def test_unknown_preset_and_field():
    with pytest.raises(ValueError, match="preset: expected one of"):
        RobotParams.preset("pioneer")
    with pytest.raises(ValueError, match="ee_height"):
        RobotParams.paper("eq41")
    with pytest.raises(ValueError, match="unknown field"):
        RobotParams.paper().replace(mass=1.0)


def test_params_are_frozen():
    with pytest.raises(AttributeError):
        RobotParams.paper().m_1 = 2.0


def test_initial_state_table5():
    s = InitialState.paper()
    np.testing.assert_array_equal(s.q0, [0.4057, -1.7734, -0.8727, 0.8727, -0.3530])
    with pytest.raises(ValueError, match="InitialState.nu0: expected shape"):
        InitialState(nu0=(0, 0, 0))
    with pytest.raises(ValueError, match="InitialState.theta"):
        InitialState(theta=float("nan"))


def test_gains_table5_and_validation(tmp_path):
    g = Gains.paper()
    assert g.k == (48.6, 37.8, 468.0) and g.K_lambda == (12250.0,)
    assert g.alpha1 == (0.036, 0.036, 3.0) and g.alpha2 == (28.0, 71.68, 0.0056)
    assert Gains(k=5.0).k == (5.0, 5.0, 5.0)
    assert Gains(k=np.diag([1.0, 2.0, 3.0])).k == (1.0, 2.0, 3.0)
    with pytest.raises(ValueError, match="Gains.k: must be diagonal"):
        Gains(k=np.ones((3, 3)))
    with pytest.raises(ValueError, match=r"Gains.alpha1: diagonal entries must be > 0"):
        Gains(alpha1=(1.0, 0.0, 1.0))
    with pytest.raises(ValueError, match=r"Gains.alpha2: expected a scalar, 3 diagonal"):
        Gains(alpha2=(1.0, 2.0))
    path = tmp_path / "g.json"
    g.to_file(path, note="round trip")
    assert Gains.from_file(path) == g
    path.write_text(json.dumps({"k": [1, 2, 3], "alpha1": 1, "alpha2": 1}))
    with pytest.raises(ValueError, match="missing \\['K_lambda'\\]"):
        Gains.from_file(path)
    path.write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        Gains.from_file(path)


@pytest.mark.parametrize("make, field", [
    (lambda: RobotParams(m_p=True), "RobotParams.m_p"),
    (lambda: RobotParams(l_1="0.5"), "RobotParams.l_1"),
    (lambda: RobotParams(g=float("nan")), "RobotParams.g"),
    (lambda: Gains(k=[True, True, True]), "Gains.k"),
    (lambda: Gains(alpha1="abc"), "Gains.alpha1"),
    (lambda: InitialState(x=None), "InitialState"),
])
def test_booleans_strings_and_nan_are_not_numbers(make, field):
    """``True`` read as 1.0 (e.g. JSON ``[true, true, true]``) is a silent wrong input: refused."""
    from casmm.errors import ConfigError

    with pytest.raises(ConfigError, match=field):
        make()


@pytest.mark.parametrize("make, field", [
    (lambda: __import__("casmm").Plane("abc"), "Plane.x_surface"),
    (lambda: __import__("casmm").Plane(float("inf")), "Plane.x_surface"),
    (lambda: __import__("casmm").TiltedPlane(point=(float("nan"), 0, 1)), "TiltedPlane.point"),
    (lambda: __import__("casmm").TiltedPlane(normal=(1, 0)), "TiltedPlane.normal"),
    (lambda: __import__("casmm").Cylinder(radius=float("inf")), "Cylinder.radius"),
    (lambda: __import__("casmm").Cylinder(radius=-1.0), "Cylinder.radius"),
    (lambda: __import__("casmm").Cylinder(x_c=True), "Cylinder.x_c"),
])
def test_surfaces_name_the_bad_field(make, field):
    from casmm.errors import ConfigError

    with pytest.raises(ConfigError, match=field):
        make()
