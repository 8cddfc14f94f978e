"""The robot drives like an ideal differential drive, stays on its wheels, and senses right."""

import math

import mujoco
import numpy as np
import pytest
from conftest import body_velocity

from qoselm_mj.world.robot import beam_angles, robot_info, robot_spec

ROBOT = robot_info()


def _world(extra="", n_beams=16, fov=360.0, cutoff=4.0, size=60):
    arena = mujoco.MjSpec.from_string(
        f"""<mujoco><worldbody><geom name="floor" type="plane" size="{size} {size} 0.1"/>
        {extra}</worldbody></mujoco>""")
    robot = robot_spec(n_beams, fov, cutoff)
    arena.option.timestep = robot.option.timestep
    arena.option.integrator = robot.option.integrator
    arena.worldbody.add_frame().attach_body(robot.body("chassis"), "robot/", "")
    m = arena.compile()
    return m, mujoco.MjData(m)


def _yaw(q):
    w, x, y, z = q[3:7]
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


@pytest.mark.parametrize("wl,wr", [(10, 10), (15, 15), (-8, -8), (-10, 10), (12, -12),
                                   (5, 10), (15, 7), (-4, -12)])
def test_kinematics_match_ideal_differential_drive(wl, wr):
    m, d = _world()
    d.ctrl[:] = [wl, wr]
    dt = m.opt.timestep
    n0, n = int(0.5 / dt), int(3.5 / dt)
    xs, yaws = [], []
    for i in range(n):
        mujoco.mj_step(m, d)
        xs.append(d.qpos[:2].copy())
        yaws.append(_yaw(d.qpos))
    xs, yaws = np.array(xs[n0:]), np.unwrap(yaws[n0:])
    vel = np.diff(xs, axis=0) / dt
    heading = np.stack([np.cos(yaws[1:]), np.sin(yaws[1:])], 1)
    v = float((vel * heading).sum(1).mean())
    w = float((yaws[-1] - yaws[0]) / ((len(yaws) - 1) * dt))
    v_ideal, w_ideal = body_velocity(ROBOT, wl, wr)
    scale_v = max(abs(v_ideal), 1e-9)
    scale_w = max(abs(w_ideal), 1e-9)
    if abs(v_ideal) > 1e-9:
        assert abs(v - v_ideal) <= 0.05 * scale_v, (v, v_ideal)
    else:
        assert abs(v) < 0.01
    if abs(w_ideal) > 1e-9:
        assert abs(w - w_ideal) <= 0.05 * scale_w, (w, w_ideal)
    else:
        assert abs(w) < 0.01


def test_ten_minutes_of_random_commands_stay_on_the_wheels():
    m, d = _world(size=200)
    rng = np.random.default_rng(0)
    wl, wr = m.geom("robot/wheel_left").id, m.geom("robot/wheel_right").id
    nsub = 20
    steps = int(600 / (nsub * m.opt.timestep))
    off = 0
    for k in range(steps):
        if k % 5 == 0:
            d.ctrl[:] = rng.uniform(-ROBOT.max_wheel_speed, ROBOT.max_wheel_speed, 2)
        mujoco.mj_step(m, d, nsub)
        g = d.contact.geom[:d.ncon]
        off += not (np.any(g == wl) and np.any(g == wr))
    assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))
    assert d.time == pytest.approx(600.0, abs=0.01)
    assert abs(d.qpos[2] - 0.04) < 0.01  # still on the floor, upright
    assert off / steps < 0.005, f"{off} of {steps} control steps with a wheel off the floor"


@pytest.mark.parametrize("distance", [0.5, 1.234, 2.8])
def test_rangefinder_reads_true_distance_to_a_box_face(distance):
    # Box face perpendicular to +x at x = distance from the sensor (robot at the origin).
    half = 0.5
    extra = f'<geom name="wall" type="box" pos="{distance + half} 0 0.25" size="{half} 2 0.25"/>'
    m, d = _world(extra)
    mujoco.mj_forward(m, d)
    angles = beam_angles()
    k = int(np.argmin(np.abs(angles)))  # the beam straight ahead
    assert abs(angles[k]) < 1e-12
    assert abs(d.sensordata[k] - distance) < 0.01
    # An oblique beam reads distance / cos(angle) when it meets the same face.
    for j, a in enumerate(angles):
        if abs(a) < math.radians(60) and abs(distance * math.tan(a)) < 1.9:
            assert abs(d.sensordata[j] - distance / math.cos(a)) < 0.01


def test_beams_never_hit_the_robot_itself():
    m, d = _world(size=200)
    rng = np.random.default_rng(1)
    for k in range(600):
        if k % 5 == 0:
            d.ctrl[:] = rng.uniform(-15, 15, 2)
        mujoco.mj_step(m, d, 20)
        r = d.sensordata[:16]
        # In an empty arena a beam reads either no hit (-1) or, if the base tilts, the
        # far floor: never a distance inside the robot's footprint.
        assert np.all((r == -1) | (r > ROBOT.radius)), r


@pytest.mark.parametrize("n,fov", [(8, 180.0), (5, 90.0), (32, 360.0), (1, 10.0)])
def test_fan_is_configurable(n, fov):
    m, d = _world('<geom name="ring" type="box" pos="0 3 0.25" size="5 0.1 0.25"/>',
                  n_beams=n, fov=fov, cutoff=2.5)
    rf = [i for i in range(m.nsensor) if m.sensor_type[i] == mujoco.mjtSensor.mjSENS_RANGEFINDER]
    assert len(rf) == n
    assert np.allclose(m.sensor_cutoff[rf], 2.5)
    mujoco.mj_forward(m, d)
    z = d.site_xmat.reshape(-1, 3, 3)[:, :, 2]
    sites = [m.sensor_objid[i] for i in rf]
    got = np.arctan2(z[sites, 1], z[sites, 0])
    assert np.allclose(np.unwrap(got), np.unwrap(beam_angles(n, fov)), atol=1e-9)
    assert np.all(d.sensordata[rf] <= 2.5)


def test_fan_options_are_validated():
    with pytest.raises(ValueError, match="n_beams"):
        robot_spec(0)
    with pytest.raises(ValueError, match="fov"):
        robot_spec(8, 400.0)
    with pytest.raises(ValueError, match="cutoff"):
        robot_spec(8, 180.0, -1.0)


def test_robot_file_names_every_element_and_uses_classes():
    import xml.etree.ElementTree as ET

    from qoselm_mj.world.robot import robot_xml

    root = ET.parse(robot_xml()).getroot()
    sections = [root.find(s) for s in ("worldbody", "actuator", "sensor")]
    n = 0
    for sec in sections:
        for el in sec.iter():
            if el is not sec and el.tag != "inertial":
                assert el.get("name"), f"unnamed <{el.tag}>"
                n += 1
    assert n > 30
    classes = {el.get("class") for el in root.iter("default")}
    assert {"robot", "wheel", "caster", "rangefinder", "wheel_motor"} <= classes
