"""The simulator object: one PyBullet client, one course, one P3-DX, contact snapshots.

Every PyBullet call of the project goes through :class:`TerrainSimulator`, which holds its own
``BulletClient``; two simulators in one process never share state.

Per physics step the recipe is: apply the controller's wheel commands and the terrain's rolling
resistance, ``stepSimulation``, then take one snapshot of contacts, wheel states and the base
(written into a :class:`~terrain_gym.trace.TraceBuffer`).
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import math
import os
import sys
import types
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pybullet
from pybullet_utils.bullet_client import BulletClient

from terrain_gym.arguments import check_bool, check_number, check_whole, is_real
from terrain_gym.controller import (
    PursuitConfig,
    pursuit_curvature,
    rate_limit,
    wheel_speeds,
)
from terrain_gym.courses import GRID_M, PROFILE_RESOLUTION_M, Course
from terrain_gym.resources import asset_file
from terrain_gym.robot import URDF_PARTS, WHEEL_JOINTS, RobotGeometry, robot_geometry
from terrain_gym.terrains import OFF_COURSE, SINKAGE, TERRAIN_COLOURS
from terrain_gym.trace import N_WHEELS, ContactTrace, TraceBuffer

GRAVITY_MPS2 = 9.81
RUT_RESISTANCE = 2.0  # c_rr added per unit rut depth / wheel radius (see terrains.Sinkage)
DIG_SPEED_MPS = 0.7  # rim speed below which a slipping tyre does not dig (see terrains.Sinkage)
SLIP_TIME_CONSTANT_S = 1.0  # slip low-pass for sinkage: sustained slip digs, a bump at a patch edge does not


@dataclass(frozen=True)
class SimConfig:
    """Physics and drive settings.

    Attributes
    ----------
    physics_hz : physics rate. 240 Hz is PyBullet's default, for which its solver is tuned; at
        1.2 m/s the wheel moves 5 mm a step, the audio profile's resolution.
    solver_iterations : constraint-solver iterations. 20 instead of PyBullet's 50: the same
        speed tracking and contact forces on our courses (measured), 10 % faster.
    control_hz : path-following and speed-ramp update rate; 60 Hz is six times the P3-DX
        firmware's 10 Hz cycle, so the controller never limits tracking.
    max_wheel_torque_nm : motor torque limit at each wheel. A 9 kg robot on the P3-DX's rated
        25 % grade needs m g sin(14 deg) r / 2 = 1.05 N m per wheel; doubled for payload.
    max_speed_mps : the P3-DX's top speed (1.2 m/s, Pioneer 3 operations manual; the paper drove 0.1 to 1.0 m/s).
    max_acceleration_mps2 : speed-ramp limit of the controller (ARIA's default translational
        acceleration is 0.3 m/s^2; 0.5 keeps 200 ms audio clips from being mostly ramps).
    lookahead and turn limit : see :class:`~terrain_gym.controller.PursuitConfig`.
    settle_s : time the robot rests after spawning, before recording starts.
    spawn_clearance_m : gap left under the highest point of the footprint at spawn.
    speed_deadband_mps : ground speed below which rolling resistance fades out (tanh width),
        so a resting robot is not pushed back and forth.
    tyre_stiffness_n_per_m, tyre_damping_n_s_per_m : vertical compliance of the pneumatic
        tyres, in series with the terrain's own. 5e4 N/m is typical of a small low-pressure
        tyre (about 0.7 mm deflection under the 34 N one wheel carries); the damping is about
        half the critical 2*sqrt(k m) for the ~3.4 kg a wheel carries.
    heightfield_stride : physics heightfield spacing in profile samples (4 x 5 mm = 2 cm).
        Each physics height is the maximum of the profile samples of its cell, because a wheel
        rests on the peaks of a texture finer than the grid. 1, 2 and 4 fit every course (its
        sides snap to 2 cm); another stride must divide each patch's sides in samples.
    slip_sinkage : let soft terrains bog the robot down (:class:`~terrain_gym.terrains.Sinkage`).
        Off by default so that the dataset generator's recordings stay those of firm driving;
        the environments switch it on.
    """

    physics_hz: float = 240.0
    solver_iterations: int = 20
    cone_friction: bool = True
    control_hz: float = 60.0
    max_wheel_torque_nm: float = 2.0
    max_speed_mps: float = 1.2
    max_acceleration_mps2: float = 0.5
    pursuit: PursuitConfig = field(default_factory=PursuitConfig)
    settle_s: float = 0.5
    spawn_clearance_m: float = 0.01
    speed_deadband_mps: float = 0.02
    tyre_stiffness_n_per_m: float = 5.0e4
    tyre_damping_n_s_per_m: float = 400.0
    heightfield_stride: int = int(round(GRID_M / PROFILE_RESOLUTION_M))
    slip_sinkage: bool = False

    def __post_init__(self) -> None:
        positive = {"physics_hz": self.physics_hz, "control_hz": self.control_hz,
                    "max_wheel_torque_nm": self.max_wheel_torque_nm, "max_speed_mps": self.max_speed_mps,
                    "max_acceleration_mps2": self.max_acceleration_mps2, "speed_deadband_mps": self.speed_deadband_mps,
                    "tyre_stiffness_n_per_m": self.tyre_stiffness_n_per_m}
        for name, value in positive.items():  # True was 1 Hz, 1 N m: a bool is no number here
            check_number(value, f"SimConfig.{name}", open_low=True, numpy=True)
        for name, value in (("settle_s", self.settle_s), ("spawn_clearance_m", self.spawn_clearance_m),
                            ("tyre_damping_n_s_per_m", self.tyre_damping_n_s_per_m)):
            check_number(value, f"SimConfig.{name}", numpy=True)
        for name, value in (("solver_iterations", self.solver_iterations), ("heightfield_stride", self.heightfield_stride)):
            check_whole(value, f"SimConfig.{name}", numpy=True)
        for name, value in (("cone_friction", self.cone_friction), ("slip_sinkage", self.slip_sinkage)):
            check_bool(value, f"SimConfig.{name}", numpy=True)  # "no" was taken as on, or failed in int() at reset
        if not isinstance(self.pursuit, PursuitConfig):  # None or a dict: an AttributeError at the first step
            raise ValueError(f"SimConfig.pursuit must be a PursuitConfig (e.g. PursuitConfig(lookahead_m=0.6)), "
                             f"got {self.pursuit!r}")

    @property
    def dt_s(self) -> float:
        return 1.0 / self.physics_hz

    @property
    def control_every(self) -> int:
        return max(1, int(round(self.physics_hz / self.control_hz)))


def check_speed(speed_mps: object, max_speed_mps: float) -> float:
    """Return ``speed_mps`` as a float, or raise ``ValueError`` saying what a speed must be."""
    if isinstance(speed_mps, (bool, np.bool_, str, bytes)):  # True was 1.0 m/s, "0.5" 0.5 m/s
        raise ValueError(f"speed must be a number in m/s, got {speed_mps!r}")
    try:
        value = float(speed_mps)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"speed must be a number in m/s, got {speed_mps!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"speed must be finite, got {speed_mps!r}")
    if not 0.0 <= value <= max_speed_mps:
        limit = ("the P3-DX's range" if max_speed_mps == SimConfig.max_speed_mps
                 else "SimConfig.max_speed_mps; the P3-DX's top speed is 1.2 m/s")
        raise ValueError(
            f"speed {value} m/s is outside [0, {max_speed_mps}] m/s "
            f"({limit}; reverse driving is not supported)"
        )
    return value


MIN_ARRIVING_SPEED_MPS = 0.05
"""The slowest constant speed a whole drive is taken at (``drive``, ``record``): the rolling
sound's floor (``RobotAcoustics.rolling_threshold_mps``); standing still the robot never arrives."""


def check_arriving_speed(speed_mps: object, what: str, given: str = "--speed", max_speed_mps: float | None = None,
                         fix: str = "") -> float:
    """:func:`check_speed` for a constant speed that must bring the robot to the end of the
    course (``what`` from start to finish: "a drive", "an episode"); the message names the speed
    as ``given`` it (``--speed``), and ends with ``fix``."""
    value = check_speed(speed_mps, SimConfig().max_speed_mps if max_speed_mps is None else max_speed_mps)
    if value < MIN_ARRIVING_SPEED_MPS:
        raise ValueError(f"{given} {speed_mps} m/s: {what} from start to finish needs at least "
                         f"{MIN_ARRIVING_SPEED_MPS} m/s (standing still, the robot would never arrive){fix}")
    return value


def check_display() -> None:
    """Raise ``RuntimeError`` where PyBullet's GUI cannot open a window: on Linux without an X
    display, where ``pybullet.connect(pybullet.GUI)`` prints "cannot connect to X server" and
    then never returns, or with a ``DISPLAY`` whose server Xlib cannot open, where it ends the
    whole process."""
    if not sys.platform.startswith("linux"):
        return
    display = os.environ.get("DISPLAY")
    if not display:
        raise RuntimeError("PyBullet's GUI (gui=True, render_mode='human', drive --gui) needs a display and DISPLAY "
                           "is not set; on a headless machine drop it, use render_mode='rgb_array' (the software "
                           "camera) or run under xvfb-run")
    if _x_display_reachable(display) is False:  # PyBullet would exit the whole process
        raise RuntimeError(f"PyBullet's GUI (gui=True, render_mode='human', drive --gui) cannot connect to the X display "
                           f"DISPLAY={display!r}; start that X server (or fix DISPLAY), run under xvfb-run, or "
                           "use render_mode='rgb_array' (the software camera)")


def _x_display_reachable(display: str) -> bool | None:
    """Whether Xlib can open ``display`` (None where libX11 is not found: cannot tell)."""
    import ctypes
    import ctypes.util

    name = ctypes.util.find_library("X11")
    if name is None:
        return None
    try:
        x11 = ctypes.CDLL(name)
    except OSError:
        return None
    x11.XOpenDisplay.restype = ctypes.c_void_p
    x11.XOpenDisplay.argtypes = [ctypes.c_char_p]
    x11.XCloseDisplay.argtypes = [ctypes.c_void_p]
    handle = x11.XOpenDisplay(display.encode())
    if not handle:
        return False
    x11.XCloseDisplay(handle)
    return True


@contextlib.contextmanager
def _c_stdout_silenced() -> Iterator[None]:
    """Send file descriptor 1 to the null device meanwhile: PyBullet's C code prints "argv[0]="
    on it at each connection, which would mix into a command's piped output (JSON, tables).
    A no-op where descriptor 1 is closed or the C library is not found."""
    fd = 1  # the C library's stdout, whatever sys.stdout is
    try:
        os.fstat(fd)
        # CDLL(None), the process's own symbols, is POSIX only (a TypeError on Windows, where the
        # C runtime is ucrtbase)
        libc = ctypes.CDLL("ucrtbase") if os.name == "nt" else ctypes.CDLL(None)
    except (OSError, TypeError):
        yield
        return
    if sys.stdout is not None:
        sys.stdout.flush()
    libc.fflush(None)  # the C library's own buffered output, before it is redirected
    saved, null = os.dup(fd), os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, fd)
        yield
    finally:
        libc.fflush(None)  # what PyBullet printed, into the null device
        os.dup2(saved, fd)
        os.close(saved)
        os.close(null)


def _max_pool(heights: np.ndarray, stride: int) -> np.ndarray:
    """Physics grid from a profile: the maximum over each ``stride`` cell, on grid nodes.

    ``heights`` has shape ``(n_x, n_y)`` with ``(n - 1)`` divisible by ``stride``; node ``k`` of
    the result takes the maximum of the samples within half a cell of it (edge samples repeated
    beyond the border). Only the nodes' windows are evaluated, not a full-resolution filter.
    """
    half = stride // 2
    padded = np.pad(heights, half, mode="edge")
    n_x, n_y = ((n - 1) // stride + 1 for n in heights.shape)
    # 2 * half + 1 samples a node: stride + 1 for the even strides, the sample itself for 1
    rows = np.maximum.reduce([padded[j : j + (n_x - 1) * stride + 1 : stride] for j in range(2 * half + 1)])
    return np.maximum.reduce([rows[:, j : j + (n_y - 1) * stride + 1 : stride] for j in range(2 * half + 1)])


def _yaw(quat_xyzw: tuple[float, float, float, float]) -> float:
    x, y, z, w = quat_xyzw
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class TerrainSimulator:
    """PyBullet world of one course with a P3-DX that follows it at a target speed.

    Parameters
    ----------
    course : the built course (see :func:`terrain_gym.courses.make_course`).
    config : physics and drive settings.
    gui : open PyBullet's GUI instead of the headless DIRECT mode.
    camera : keep PyBullet's software renderer for :meth:`camera_image`. Without it, building
        the ground is faster (the renderer meshes every heightfield for display: about 0.1 s a
        course); physics is the same. The dataset generator and the environments without
        ``rgb_array`` rendering switch it off.

    Use as a context manager, or call :meth:`close` to release the PyBullet client.
    """

    def __init__(self, course: Course, config: SimConfig | None = None, gui: bool = False,
                 camera: bool = True) -> None:
        if gui:
            check_display()
        if not isinstance(course, Course):  # a name or segments: an AttributeError deep inside before
            raise TypeError(f"TerrainSimulator takes a built Course (e.g. make_course({course!r})), got "
                            f"{type(course).__name__}")
        if config is not None and not isinstance(config, SimConfig):
            raise TypeError(f"config must be a SimConfig (e.g. SimConfig(physics_hz=240)), got {type(config).__name__}")
        self.course = course
        self.config = config or SimConfig()
        self.geometry = robot_geometry()
        check_drivable(course, self.geometry)
        _check_stride(course, self.config.heightfield_stride)
        if gui:  # the GUI's start-up messages (OpenGL, X) are its diagnostics: left on
            self._client: BulletClient | None = BulletClient(connection_mode=pybullet.GUI)
        else:
            with _c_stdout_silenced():
                self._client = BulletClient(connection_mode=pybullet.DIRECT)
        self.camera = camera or gui
        if not self.camera:
            # The software renderer is a statically linked plugin; unloading it stops PyBullet
            # from building a display mesh for each body (the bodies and contacts are unchanged).
            self._client.unloadPlugin(self._client.loadPlugin("tinyRendererPlugin"))
        self._buffer = TraceBuffer()
        # Lookup tables indexed by patch index; the last entry (index -1) is off the course.
        self._terrain_table = [p.terrain_index for p in course.patches] + [OFF_COURSE]
        self._rolling = [p.params.rolling_resistance for p in course.patches] + [0.012]
        self._sinkage = [SINKAGE.get(p.terrain) for p in course.patches] + [None]
        self._bounds = [(p.x_min, p.x_max, p.y_min, p.y_max) for p in course.patches]
        self.reset()

    # -- life cycle -------------------------------------------------------------------------
    @property
    def client(self) -> BulletClient:
        if self._client is None:
            raise RuntimeError("this TerrainSimulator is closed; create a new one")
        return self._client

    def close(self) -> None:
        """Disconnect the PyBullet client (idempotent)."""
        client = getattr(self, "_client", None)
        if client is not None:
            try:
                client.disconnect()
            except pybullet.error:
                pass
            self._client = None

    def __enter__(self) -> "TerrainSimulator":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __del__(self) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._client is None

    def reset(self) -> None:
        """Rebuild the world from scratch, spawn the robot at the start, settle it.

        The target speed goes back to 0 (call :meth:`set_target_speed` again), the clock to 0 and
        the recorded snapshots are dropped.

        The world is rebuilt (not only the robot moved back) so that a reset simulator and a
        new one run bit-identically: PyBullet keeps warm-start contact caches otherwise.
        """
        c = self.client
        self._bind_hot_calls()
        c.resetSimulation()
        cfg = self.config
        c.setGravity(0.0, 0.0, -GRAVITY_MPS2)
        c.setPhysicsEngineParameter(
            fixedTimeStep=cfg.dt_s, numSolverIterations=cfg.solver_iterations, numSubSteps=0,
            deterministicOverlappingPairs=1, enableConeFriction=int(cfg.cone_friction),
        )
        self._build_ground()
        self._spawn_robot()
        self._time_s = 0.0
        self._step_count = 0
        self._target_speed = 0.0
        self._command_speed = 0.0
        self._wheel_targets = (0.0, 0.0)
        self._last_normal = [0.0] * N_WHEELS
        self._last_patch = [-1] * N_WHEELS
        self._last_contact = [(0.0, 0.0, 0.0)] * N_WHEELS
        self._last_ground_speed = [0.0] * N_WHEELS
        self._rut_m = [0.0] * N_WHEELS
        self._slip_lp = [0.0] * N_WHEELS
        self._forward = (1.0, 0.0)
        self._prev_velocity: tuple[float, ...] = (0.0, 0.0, 0.0)
        for _ in range(int(round(cfg.settle_s * cfg.physics_hz))):
            self._physics_step(record=False)
        self._time_s = 0.0
        self._step_count = 0
        self._buffer.drain()

    def _build_ground(self) -> None:
        c = self.client
        stride = self.config.heightfield_stride
        spacing = PROFILE_RESOLUTION_M * stride
        # A plane under the course catches a robot that leaves it (recorded as OFF_COURSE).
        plane = c.createCollisionShape(pybullet.GEOM_PLANE)
        self._plane_id = c.createMultiBody(0, plane, basePosition=[0.0, 0.0, -0.03])
        c.changeDynamics(self._plane_id, -1, lateralFriction=0.8, restitution=0.05)
        self._patch_body: dict[int, int] = {}
        for patch in self.course.patches:
            heights = _max_pool(self.course.profile(patch.index), stride)
            n_x, n_y = heights.shape
            shape = c.createCollisionShape(
                pybullet.GEOM_HEIGHTFIELD,
                meshScale=[spacing, spacing, 1.0],
                # PyBullet reads heightfieldData[i + j * rows] with i along x.
                heightfieldData=heights.T.ravel().tolist(),
                numHeightfieldRows=n_x,
                numHeightfieldColumns=n_y,
            )
            # A heightfield is centred on its bounding box, heights included.
            centre_z = 0.5 * (float(heights.min()) + float(heights.max()))
            body = c.createMultiBody(
                0, shape,
                basePosition=[patch.x_min + 0.5 * (n_x - 1) * spacing,
                              patch.y_min + 0.5 * (n_y - 1) * spacing, centre_z],
            )
            prm = patch.params
            dynamics: dict[str, float] = dict(
                lateralFriction=prm.lateral_friction,
                rollingFriction=0.0,  # rolling resistance is applied as a force, see terrains.py
                spinningFriction=prm.spinning_friction_m,
                restitution=prm.restitution,
            )
            if prm.is_soft:
                dynamics.update(
                    contactStiffness=prm.contact_stiffness_n_per_m,
                    contactDamping=prm.contact_damping_n_s_per_m,
                )
            c.changeDynamics(body, -1, **dynamics)
            self._patch_body[body] = patch.index
            if self.camera:  # the GUI's and the software camera's frames show the terrain (visual only)
                c.changeVisualShape(body, -1, rgbaColor=_terrain_colour(patch.terrain_index))

    def _spawn_robot(self) -> None:
        c = self.client
        g = self.geometry
        start, nxt = self.course.path_xy[0], self.course.path_xy[1]
        heading = np.arctan2(nxt[1] - start[1], nxt[0] - start[0])
        d = np.array([math.cos(heading), math.sin(heading)])
        n = np.array([-d[1], d[0]])
        # Rear of the chassis SPAWN_INSET_M inside the course.
        base_xy = start + _spawn_progress_m(g) * d
        offsets = [(a, b) for a in np.linspace(-0.5, 0.5, 5) * g.length_m
                   for b in np.linspace(-0.5, 0.5, 5) * (g.track_m + 0.05)]
        footprint = np.array([base_xy + a * d + b * n for a, b in offsets])
        ground = float(np.max(self.course.height_at(footprint)))
        position = [base_xy[0], base_xy[1], ground + g.base_height_m + self.config.spawn_clearance_m]
        orientation = pybullet.getQuaternionFromEuler([0.0, 0.0, float(heading)])
        with asset_file(*URDF_PARTS) as urdf:
            self._robot = c.loadURDF(
                str(urdf), position, orientation, flags=pybullet.URDF_USE_INERTIA_FROM_FILE
            )
        names = {c.getJointInfo(self._robot, j)[1].decode(): j for j in range(c.getNumJoints(self._robot))}
        self._wheels = [names[name] for name in WHEEL_JOINTS]
        for link in range(-1, c.getNumJoints(self._robot)):
            # PyBullet's default 0.04 velocity damping would add a loss the terrain does not cause.
            c.changeDynamics(self._robot, link, linearDamping=0.0, angularDamping=0.0)
        for link in self._wheels:
            c.changeDynamics(self._robot, link, contactStiffness=self.config.tyre_stiffness_n_per_m,
                             contactDamping=self.config.tyre_damping_n_s_per_m)
        c.setJointMotorControlArray(
            self._robot, self._wheels, pybullet.VELOCITY_CONTROL,
            targetVelocities=[0.0, 0.0], forces=[self.config.max_wheel_torque_nm] * N_WHEELS,
        )

    # -- commands -------------------------------------------------------------------------------
    def set_target_speed(self, speed_mps: float) -> None:
        """Set the forward speed the controller ramps to, m/s, in ``[0, max_speed_mps]``."""
        self.client  # raises if closed
        self._target_speed = check_speed(speed_mps, self.config.max_speed_mps)

    @property
    def target_speed_mps(self) -> float:
        return self._target_speed

    # -- stepping ---------------------------------------------------------------------------------
    def step(self, n_steps: int = 1) -> None:
        """Advance ``n_steps`` physics steps, recording one snapshot each."""
        self.client  # raises if closed: the bound calls below would fail less clearly
        if isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)) or n_steps < 0:
            raise ValueError(f"n_steps must be a whole number of physics steps >= 0, got {n_steps!r}")
        for _ in range(int(n_steps)):
            if self._step_count % self.config.control_every == 0:
                self._control()
            self._physics_step(record=True)

    def run_for(self, seconds: float) -> None:
        """Advance by ``seconds`` of simulated time (rounded to whole physics steps)."""
        if not (is_real(seconds, numpy=True) and math.isfinite(seconds) and seconds >= 0):  # type: ignore[arg-type]  # True was 1 s
            raise ValueError(f"seconds must be a finite time >= 0, got {seconds!r}")
        self.step(int(round(seconds * self.config.physics_hz)))

    def _control(self) -> None:
        cfg = self.config
        pos, orn = self._hot.getBasePositionAndOrientation(self._robot)
        path = self.course.polyline
        target = path.point_at(path.project(pos[0], pos[1]) + cfg.pursuit.lookahead_m)
        kappa = pursuit_curvature(pos, _yaw(orn), target)
        dt = cfg.dt_s * cfg.control_every
        self._command_speed = rate_limit(self._command_speed, self._target_speed, cfg.max_acceleration_mps2, dt)
        limit = cfg.pursuit.max_yaw_rate_radps
        yaw_rate = min(limit, max(-limit, self._command_speed * kappa))
        left, right = wheel_speeds(self._command_speed, yaw_rate, self.geometry.track_m,
                                   self.geometry.wheel_radius_m)
        self._hot.setJointMotorControlArray(
            self._robot, self._wheels, pybullet.VELOCITY_CONTROL,
            targetVelocities=[left, right], forces=[cfg.max_wheel_torque_nm] * N_WHEELS,
        )

    def _bind_hot_calls(self) -> None:
        # The per-step calls, bound to this client once: BulletClient's attribute lookup costs
        # about 1.5 us a call, 8 % of a physics step.
        cid = self.client._client
        def bind(name: str):  # noqa: ANN202
            return functools.partial(getattr(pybullet, name), physicsClientId=cid)
        self._hot = types.SimpleNamespace(**{name: bind(name) for name in (
            "stepSimulation", "applyExternalForce", "getBasePositionAndOrientation", "getBaseVelocity",
            "getJointStates", "getLinkStates", "getContactPoints", "setJointMotorControlArray",
        )})

    def _apply_rolling_resistance(self) -> None:
        # F = c_rr * N against the wheel's ground velocity, at the contact point (the terrain's
        # rolling resistance, see terrains.py); a tanh fades it out at rest.
        c = self._hot
        fx, fy = self._forward
        for w in range(N_WHEELS):
            normal = self._last_normal[w]
            if normal <= 0.0:
                continue
            c_rr = self._rolling[self._last_patch[w]]
            if self._rut_m[w] > 0.0:
                c_rr += RUT_RESISTANCE * self._rut_m[w] / self.geometry.wheel_radius_m
            magnitude = c_rr * normal * math.tanh(
                self._last_ground_speed[w] / self.config.speed_deadband_mps
            )
            c.applyExternalForce(self._robot, self._wheels[w], (-magnitude * fx, -magnitude * fy, 0.0),
                                 self._last_contact[w], pybullet.WORLD_FRAME)

    def _physics_step(self, record: bool) -> None:
        self._apply_rolling_resistance()
        self._hot.stepSimulation()
        self._time_s += self.config.dt_s
        self._step_count += 1
        self._snapshot(record)

    def _patch_of(self, x: float, y: float, hint: int) -> int:
        # The wheel is almost always on the patch of the previous step: test it first.
        b = self._bounds
        if hint >= 0:
            x0, x1, y0, y1 = b[hint]
            if x0 <= x <= x1 and y0 <= y <= y1 and not (hint + 1 < len(b) and _inside(b[hint + 1], x, y)):
                return hint
        for k in range(len(b) - 1, -1, -1):  # later patch wins on a shared edge
            if _inside(b[k], x, y):
                return k
        return -1

    def _snapshot(self, record: bool) -> None:
        # Plain floats, not numpy: this runs every physics step and small-array numpy
        # calls would cost more than the physics itself.
        c = self._hot
        robot = self._robot
        r = self.geometry.wheel_radius_m
        wheels = self._wheels
        pos, orn = c.getBasePositionAndOrientation(robot)
        lin, ang = c.getBaseVelocity(robot)
        joints = c.getJointStates(robot, wheels)
        links = c.getLinkStates(robot, wheels, computeLinkVelocity=1)
        contacts = c.getContactPoints(bodyA=robot)

        # Axle direction = the chassis' y axis; the wheel heading is the axle turned -90 deg in
        # the ground plane.
        qx, qy, qz, qw = orn
        ax, ay = 2.0 * (qx * qy - qw * qz), 1.0 - 2.0 * (qx * qx + qz * qz)
        norm = math.hypot(ax, ay) or 1.0
        ax, ay = ax / norm, ay / norm
        fx, fy = ay, -ax

        normal = [0.0, 0.0]
        wsum = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
        for cp in contacts:
            link = cp[3]
            w = 0 if link == wheels[0] else 1 if link == wheels[1] else -1
            if w < 0:
                continue
            force, p = cp[9], cp[6]
            normal[w] += force
            acc = wsum[w]
            acc[0] += force * p[0]
            acc[1] += force * p[1]
            acc[2] += force * p[2]
        contact = []
        patch = []
        ground = []
        lateral = []
        for w in range(N_WHEELS):
            centre, vel = links[w][0], links[w][6]
            if normal[w] > 0.0:
                inv = 1.0 / normal[w]
                point = (wsum[w][0] * inv, wsum[w][1] * inv, wsum[w][2] * inv)
            else:
                point = (centre[0], centre[1], centre[2] - r)
            contact.append(point)
            patch.append(self._patch_of(point[0], point[1], self._last_patch[w]))
            ground.append(vel[0] * fx + vel[1] * fy)
            lateral.append(vel[0] * ax + vel[1] * ay)
        self._last_normal = normal
        self._last_patch = patch
        self._last_contact = contact
        self._last_ground_speed = ground
        self._forward = (fx, fy)
        if self.config.slip_sinkage:
            self._dig(patch, ground, joints)
        inv_dt = self.config.physics_hz
        pv = self._prev_velocity
        acceleration = ((lin[0] - pv[0]) * inv_dt, (lin[1] - pv[1]) * inv_dt, (lin[2] - pv[2]) * inv_dt)
        self._prev_velocity = lin
        if not record:
            return
        w0, w1 = joints[0][1], joints[1][1]
        r0, r1 = w0 * r, w1 * r
        n0, n1 = normal
        p0, p1 = patch
        # One flat row in TRACE_LAYOUT order (see trace.py).
        self._buffer.append((
            self._time_s, self._command_speed, *pos, *orn, *lin, *ang, *acceleration,
            n0, n1, r0 - ground[0], r1 - ground[1], *lateral, w0, w1, r0, r1, *ground,
            joints[0][3], joints[1][3], *contact[0], *contact[1], n0 > 0.0, n1 > 0.0,
            self._terrain_table[p0], self._terrain_table[p1], p0, p1,
        ))

    def _dig(self, patch: list[int], ground: list[float], joints: Any) -> None:
        # Slip sinkage (terrains.Sinkage): the rut deepens with excess slip, relaxes with rolling.
        r = self.geometry.wheel_radius_m
        dt = self.config.dt_s
        for w in range(N_WHEELS):
            soil = self._sinkage[patch[w]]
            if soil is None:
                self._rut_m[w] = 0.0  # firm ground: the wheel is out of any rut
                continue
            rolling = joints[w][1] * r
            slip = (rolling - ground[w]) / max(abs(rolling), 0.05)
            # The soil responds to the sustained slip, not to the solver's step-to-step jitter.
            self._slip_lp[w] += (slip - self._slip_lp[w]) * dt / SLIP_TIME_CONSTANT_S
            # Only a fast-spinning tyre throws soil out of its rut; a slow one compacts it.
            dig = soil.dig_rate * max(0.0, self._slip_lp[w] - soil.critical_slip) * max(0.0, abs(rolling) - DIG_SPEED_MPS)
            relax = self._rut_m[w] * abs(ground[w]) / soil.relax_m
            self._rut_m[w] = min(0.5 * r, max(0.0, self._rut_m[w] + (dig - relax) * dt))

    @property
    def rut_depth_m(self) -> tuple[float, float]:
        """Current slip-sinkage rut depth under each wheel (0 unless ``slip_sinkage``)."""
        return (self._rut_m[0], self._rut_m[1])

    # -- observation helpers ---------------------------------------------------------------------
    def drain_trace(self) -> ContactTrace:
        """Return the snapshots recorded since the last drain (or reset) and forget them."""
        return self._buffer.drain()

    @property
    def pending_steps(self) -> int:
        """Snapshots recorded since the last drain."""
        return len(self._buffer)

    def peek_trace(self) -> ContactTrace:
        """Return the snapshots recorded since the last drain without forgetting them."""
        return self._buffer.to_trace()

    @property
    def time_s(self) -> float:
        return self._time_s

    def base_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Chassis position (m) and orientation quaternion (x, y, z, w), world frame."""
        pos, orn = self.client.getBasePositionAndOrientation(self._robot)
        return np.array(pos), np.array(orn)

    def progress_m(self) -> float:
        """Distance along the course's path of the point nearest the robot."""
        return self.course.progress(self.base_pose()[0][:2])

    def camera_image(self, width: int = 320, height: int = 240) -> np.ndarray:
        """An RGB frame (``(height, width, 3)`` uint8) from a camera behind and above the robot,
        drawn by PyBullet's software renderer (no display needed). ``width`` and ``height`` are
        pixels, whole numbers from 1 to :data:`MAX_CAMERA_PIXELS` each."""
        if not self.camera:
            raise RuntimeError("this TerrainSimulator was created with camera=False; "
                               "create it with camera=True to take camera images")
        for name, value in (("width", width), ("height", height)):
            # a negative or huge size aborted the whole process (std::bad_alloc), 0 divided by zero
            if not (is_real(value, numpy=True) and isinstance(value, (int, np.integer)) and 1 <= value <= MAX_CAMERA_PIXELS):
                raise ValueError(f"camera_image's {name} must be a whole number of pixels from 1 to "
                                 f"{MAX_CAMERA_PIXELS}, got {value!r}")
        width, height = int(width), int(height)
        c = self.client
        pos, orn = c.getBasePositionAndOrientation(self._robot)
        yaw = math.degrees(_yaw(orn))
        view = c.computeViewMatrixFromYawPitchRoll(cameraTargetPosition=pos, distance=1.6, yaw=yaw - 90.0,
                                                   pitch=-30.0, roll=0.0, upAxisIndex=2)
        projection = c.computeProjectionMatrixFOV(fov=60.0, aspect=width / height, nearVal=0.05, farVal=30.0)
        _, _, rgba, _, _ = c.getCameraImage(width, height, view, projection, renderer=pybullet.ER_TINY_RENDERER)
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3].copy()

    @property
    def finished(self) -> bool:
        """True once the chassis' centre is within 0.355 m of the path's end, along the path
        (:func:`_finish_distance_m`; its front is then 0.145 m from the end).

        The simulator does not stop the robot there: stepped on, it keeps its target speed and
        pure pursuit steers it round the path's end point, off the course (``terrain_index`` -1).
        Check ``finished`` (as :func:`~terrain_gym.drive.drive_course` does), or
        ``set_target_speed(0)``, to end a drive at the finish."""
        return self.progress_m() >= self.course.path_length_m - _finish_distance_m(self.geometry)


SPAWN_INSET_M = 0.05
"""How far inside the course the chassis' rear is when the robot spawns."""
FINISH_MARGIN_M = 0.1
"""The robot has finished when its front is this close to the path's end."""
MIN_DRIVE_M = 0.1
"""The least a course must leave to drive between the spawn and the finish (:func:`check_drivable`)."""
MAX_CAMERA_PIXELS = 4096
"""The largest width or height :meth:`TerrainSimulator.camera_image` draws (PyBullet's software
renderer allocates its buffers whole: a size of 100,000 aborted the process)."""


def _spawn_progress_m(g: RobotGeometry) -> float:
    """Where along the path the chassis' centre (the progress point) is at the spawn."""
    return SPAWN_INSET_M + 0.5 * g.length_m


def _finish_distance_m(g: RobotGeometry) -> float:
    """How far before the path's end the progress point is when the robot has finished."""
    return FINISH_MARGIN_M + 0.5 * g.length_m + g.axle_ahead_m


def check_drivable(course: Course, geometry: RobotGeometry | None = None) -> None:
    """Refuse a course too short to drive: one shorter than the spawn's progress, the finish
    distance (:attr:`TerrainSimulator.finished`) and :data:`MIN_DRIVE_M` together."""
    g = geometry or robot_geometry()
    shortest = _spawn_progress_m(g) + _finish_distance_m(g) + MIN_DRIVE_M
    if course.path_length_m < shortest:  # drive's trace was empty (an IndexError), record a one-step episode
        raise ValueError(f"course {course.name!r} is {course.path_length_m:.2f} m long: the robot spawns "
                         f"{_spawn_progress_m(g):.2f} m into a course and stops {_finish_distance_m(g):.2f} m "
                         f"before its end, so a course needs at least {shortest:.2f} m; lengthen its segments")


def _check_stride(course: Course, stride: int) -> None:
    """Refuse a ``heightfield_stride`` whose grid does not fit a patch: its nodes would stop short
    of the patch's far edges (a stride of 3 left a 1 m patch's last centimetre without ground)."""
    for patch in course.patches:
        samples = [round(side / PROFILE_RESOLUTION_M) for side in patch.size_xy]
        if any(n % stride for n in samples):
            spacing = 100 * stride * PROFILE_RESOLUTION_M
            raise ValueError(f"SimConfig.heightfield_stride={stride} ({spacing:g} cm physics grid) does not fit patch "
                             f"{patch.index} ({patch.terrain}, {patch.size_xy[0]:.2f} x {patch.size_xy[1]:.2f} m): "
                             f"its sides must be whole multiples of {spacing:g} cm; use a stride of 1, 2 or 4 (5 mm, "
                             "1 or 2 cm), which fit every course, or change the course's lengths")


def _inside(bounds: tuple[float, float, float, float], x: float, y: float) -> bool:
    return bounds[0] <= x <= bounds[1] and bounds[2] <= y <= bounds[3]


def _terrain_colour(index: int) -> list[float]:
    hex_colour = TERRAIN_COLOURS[index].lstrip("#")
    return [int(hex_colour[i : i + 2], 16) / 255.0 for i in (0, 2, 4)] + [1.0]
