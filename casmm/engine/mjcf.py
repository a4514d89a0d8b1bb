"""MJCF written from :class:`~casmm.params.RobotParams`: the planar description and the XML helpers.

Owns the number formatting every casmm MJCF uses (:func:`mjcf_numbers`, full ``repr`` precision,
so the engine reads the very floats casmm's model uses) and the point-mass stand-in inertia
(:data:`POINT_INERTIA`); :mod:`casmm.engine.scene` writes the rolling scene with them.

The planar descriptions let an independent rigid-body engine (MuJoCo) check the CasADi model:
the same numbers, but kinematics and dynamics computed by code nobody here
wrote. The engine is an optional dependency; this module only writes XML.

Two planar variants are produced by :func:`planar_mjcf`:

* ``wheels=False``: joints ``x, y, theta, theta_1, theta_2`` exactly as q.
  Wheels are not coordinates, so their yaw inertia is added to the platform
  and their spin inertia cannot appear (compare with ``I_w_zz = 0``).
* ``wheels=True``: two wheel hinge joints after ``theta`` (q7 = x, y, theta,
  phi_L, phi_R, theta_1, theta_2). Wheel bodies sit at the COG (their
  translational mass is part of ``m_p``, as in casmm); projecting M7 with the
  rolling constraints must reproduce casmm's ``M_j``.
"""

from __future__ import annotations

from casmm.errors import ConfigError
from casmm.params import RobotParams

__all__ = ["planar_mjcf", "mjcf_numbers", "POINT_INERTIA"]

#: Stand-in inertia of a point mass (kg m^2). MuJoCo rejects moving bodies with zero inertia; the
#: sensor point mass gets this one, 1e-10 of the smallest link inertia it is added to and so
#: below the 1e-9 relative tolerance of the cross-check (and every tolerance of the scene).
POINT_INERTIA = 1e-15


def mjcf_numbers(*vals) -> str:
    """``vals`` as an MJCF attribute: space-separated ``repr`` of each float (no rounding)."""
    return " ".join(repr(float(v)) for v in vals)


_f = mjcf_numbers


def planar_mjcf(params: RobotParams, wheels: bool = False) -> str:
    """MJCF of the planar mobile manipulator for inertia/bias cross-checks.

    Parameters
    ----------
    params : RobotParams
    wheels : bool
        Add the two wheel hinge joints (see module docstring).

    Returns
    -------
    str
        MJCF XML; the tip is the site ``tip``.
    """
    P = params
    if wheels:
        m_platform = P.m_p - 2 * P.m_w
        if m_platform <= 0:
            raise ConfigError(f"RobotParams.m_w: 2*m_w must be < m_p for the wheeled description, got {P.m_w}")
        izz = P.I_p_zz
        wheel_xml = "".join(
            f"""
      <body name="wheel_{side}" pos="0 0 0">
        <joint name="phi_{side}" type="hinge" axis="0 1 0"/>
        <inertial pos="0 0 0" mass="{P.m_w!r}" diaginertia="{_f(P.I_w_xx, P.I_w_zz, P.I_w_xx)}"/>
      </body>"""
            for side in ("L", "R"))
    else:
        m_platform = P.m_p
        izz = P.I_p_zz + 2 * P.I_w_xx
        wheel_xml = ""
    return f"""<mujoco model="casmm_planar">
  <option gravity="0 0 {-P.g!r}" integrator="RK4" timestep="0.001"/>
  <worldbody>
    <body name="platform" pos="0 0 {P.z_cog!r}">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="theta" type="hinge" axis="0 0 1"/>
      <inertial pos="0 0 0" mass="{m_platform!r}" diaginertia="{_f(P.I_p_xx, P.I_p_yy, izz)}"/>{wheel_xml}
      <body name="link1" pos="{P.d!r} 0 {P.z_arm!r}">
        <joint name="theta_1" type="hinge" axis="0 0 1"/>
        <inertial pos="0 0 {P.l_1!r}" mass="{P.m_1!r}" diaginertia="{_f(P.I_1_xx, P.I_1_yy, P.I_1_zz)}"/>
        <body name="link2" pos="0 0 {2 * P.l_1!r}">
          <joint name="theta_2" type="hinge" axis="0 -1 0"/>
          <inertial pos="{P.l_2!r} 0 0" mass="{P.m_2!r}" diaginertia="{_f(P.I_2_zz, P.I_2_yy, P.I_2_xx)}"/>
          <body name="sensor" pos="{2 * P.l_2!r} 0 0">
            <inertial pos="0 0 0" mass="{P.m_sensor!r}" diaginertia="{_f(*[POINT_INERTIA] * 3)}"/>
            <site name="tip" pos="0 0 0"/>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""
