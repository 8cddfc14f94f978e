"""The differential-drive robot: its MJCF (models/robot.xml), its dimensions, its sensor fan.

The robot file is the single source of the robot's geometry; everything else (planner
radius, kinematics, the rangefinder fan) is read from it here.
"""

from __future__ import annotations

import functools
import math
import os
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from .options import ENV_DEFAULTS

PREFIX = "robot/"
# The sensor fan's defaults are the [env] settings' (world.options, their one source).
DEFAULT_BEAMS = ENV_DEFAULTS["n_beams"]
DEFAULT_FOV = ENV_DEFAULTS["fov"]
DEFAULT_CUTOFF = ENV_DEFAULTS["cutoff"]
MAX_BEAMS = 360


def models_dir() -> Path:
    """Directory holding robot.xml and scenarios/ (override with QOSELM_MJ_MODELS)."""
    env = os.environ.get("QOSELM_MJ_MODELS")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2] / "models"


def robot_xml() -> Path:
    return models_dir() / "robot.xml"


@dataclass(frozen=True)
class RobotInfo:
    """Dimensions read from models/robot.xml."""

    radius: float  # footprint disc (the base geom)
    wheel_radius: float
    half_track: float  # half the distance between the wheel contact points
    max_wheel_speed: float  # rad/s, from the actuators' ctrlrange
    sensor_height: float  # height of the rangefinder plane above the floor
    base_bottom: float  # lowest point of the base disc above the floor
    timestep: float
    integrator: int

    def wheel_speeds(self, v: float, omega: float) -> tuple[float, float]:
        """Wheel angular velocities (left, right) for forward speed v and yaw rate omega."""
        wl = (v - omega * self.half_track) / self.wheel_radius
        wr = (v + omega * self.half_track) / self.wheel_radius
        return wl, wr


@functools.lru_cache(maxsize=None)
def _robot_info_cached(path: str) -> RobotInfo:
    spec = mujoco.MjSpec.from_file(path)
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    base = model.geom("base")
    chassis = model.body("chassis")
    wl = model.body("wheel_left")
    wr = model.body("wheel_right")
    wheel_geom = model.geom("wheel_left")
    # The chassis body origin is at axle height when the wheels rest on the floor.
    axle_z = float(data.xpos[chassis.id][2])
    wheel_radius = float(wheel_geom.size[0])
    floor_z = axle_z - wheel_radius
    sensor_site = model.site(0)
    sensor_z = float(data.site_xpos[sensor_site.id][2]) - floor_z
    base_bottom = float(data.geom_xpos[base.id][2] - base.size[1]) - floor_z
    ctrl = model.actuator_ctrlrange
    return RobotInfo(
        radius=float(base.size[0]),
        wheel_radius=wheel_radius,
        half_track=float(abs(data.xpos[wl.id][1] - data.xpos[wr.id][1]) / 2),
        max_wheel_speed=float(np.min(np.abs(ctrl))),
        sensor_height=sensor_z,
        base_bottom=base_bottom,
        timestep=float(model.opt.timestep),
        integrator=int(model.opt.integrator),
    )


def robot_info() -> RobotInfo:
    return _robot_info_cached(str(robot_xml()))


def beam_angles(n_beams: int = DEFAULT_BEAMS, fov: float = DEFAULT_FOV) -> np.ndarray:
    """Beam yaw angles (radians, robot frame, +x forward, counter-clockwise).

    A full circle (fov = 360) spaces n beams evenly starting behind the robot
    (-180 deg); a partial fan spreads them from -fov/2 to +fov/2 inclusive.
    """
    if fov >= 360.0 - 1e-9:
        deg = -180.0 + 360.0 * np.arange(n_beams) / n_beams
    elif n_beams == 1:
        deg = np.zeros(1)
    else:
        deg = np.linspace(-fov / 2, fov / 2, n_beams)
    return np.deg2rad(deg)


def validate_fan(n_beams, fov, cutoff):
    """Raise ValueError with a one-line reason if the fan options are out of range."""
    if not isinstance(n_beams, (int, np.integer)) or not 1 <= n_beams <= MAX_BEAMS:
        raise ValueError(f"n_beams must be an integer in 1..{MAX_BEAMS}, got {n_beams!r}")
    if not (isinstance(fov, (int, float)) and math.isfinite(fov) and 0 < fov <= 360):
        raise ValueError(f"fov must be in (0, 360] degrees, got {fov!r}")
    if not (isinstance(cutoff, (int, float)) and math.isfinite(cutoff) and cutoff > 0):
        raise ValueError(f"cutoff must be a positive distance in metres, got {cutoff!r}")


def robot_spec(n_beams: int = DEFAULT_BEAMS, fov: float = DEFAULT_FOV,
               cutoff: float = DEFAULT_CUTOFF) -> mujoco.MjSpec:
    """The robot as an MjSpec, with the rangefinder fan rebuilt if the options differ."""
    validate_fan(n_beams, fov, cutoff)
    spec = mujoco.MjSpec.from_file(str(robot_xml()))
    sensors = [s for s in spec.sensors if s.type == mujoco.mjtSensor.mjSENS_RANGEFINDER]
    default_fan = (n_beams == DEFAULT_BEAMS and abs(fov - DEFAULT_FOV) < 1e-9)
    if default_fan:
        for s in sensors:
            s.cutoff = float(cutoff)
        return spec
    chassis = spec.body("chassis")
    template = spec.site(sensors[0].objname)
    pos = np.array(template.pos, float)
    intprm = np.array(sensors[0].intprm)  # the reading's data spec ("dist")
    for s in sensors:
        site = spec.site(s.objname)
        spec.delete(s)
        spec.delete(site)
    for k, a in enumerate(beam_angles(n_beams, fov)):
        name = f"rangefinder_{k:02d}" if n_beams <= 100 else f"rangefinder_{k:03d}"
        site = chassis.add_site(default=spec.find_default("rangefinder"), name=name,
                                pos=pos, zaxis=[math.cos(a), math.sin(a), 0.0])
        sensor = spec.add_sensor(name=name, type=mujoco.mjtSensor.mjSENS_RANGEFINDER,
                                 objtype=mujoco.mjtObj.mjOBJ_SITE, objname=name)
        sensor.intprm = intprm
        sensor.cutoff = float(cutoff)
    return spec
