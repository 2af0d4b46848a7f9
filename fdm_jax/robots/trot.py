"""Trot controller for the quadruped: a pure JAX function of (state, qpos, qvel, command, height grid).

A diagonal trot (LF+RH, RF+LH) with Raibert foot placement, stance feet moved with the command, leg inverse
kinematics to joint position targets, and a gravity feed-forward folded into those targets (the actuators
are position servos). Stability comes from roll and pitch feedback and an acceleration limit on the command.

The perceptive variant reads the terrain as a robot reads its elevation map: each foothold is shifted along
the heading off step edges and lands at the terrain height, each swing clears the highest terrain between
lift-off and touchdown, a touchdown point is kept once the foot is low, and the body height and pitch follow
a line fitted to the terrain under the body. Its reach is capped (``max_step_up``, ``max_pitch``), so
obstacles taller than that stay obstacles. The blind variant assumes flat ground at the height its stance
feet report (forward kinematics).

Per-leg arrays are ordered LF, RF, LH, RH. ``feet_xy_heading`` is in the heading frame (origin at the base,
yawed with it); heights are world z.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from flax import struct

from fdm_jax.geometry import matrix_to_rpy, rotate_2d, rotation_from_quat, rpy_to_matrix
from fdm_jax.robots.kinematics import QuadrupedGeometry, legs_inverse, legs_jacobian
from fdm_jax.robots.kinematics import feet_world as measured_feet_world
from fdm_jax.terrain.grid import HeightGrid, height_at

# Diagonal pairs LF+RH and RF+LH, half a cycle apart.
_LEG_PHASE_OFFSET = (0.0, 0.5, 0.5, 0.0)


@dataclasses.dataclass(frozen=True)
class TrotConfig:
    """Gait and feedback parameters (SI units, times in seconds, fractions of a cycle or of swing/stance).

    ``kp`` must equal the actuators' kp in the MJCF: it turns the feed-forward torque into a position offset.
    ``max_turn_accel`` (m/s^2) and ``command_scale`` bound the commands the gait tracks (`feasible_command`);
    with them and the integral limit, 64 robots on the plane under the training commands for 60 s fell 0
    times at each of three seeds (12 and 19 falls without; `tests/test_locomotion.py`).
    ``feedforward_fraction`` of the weight is fed forward, the servos' stiffness carries the rest: the full
    weight kicked the body at touchdown on stairs. ``touchdown_latch``
    is the swing progress after which the touchdown point is no longer re-planned. ``shank_reach``: how
    far ahead of a hind foot (behind a front one) a foothold keeps clear of rising terrain, so that the
    shank, which collides, clears the riser: on 0.15 m stairs at seeds 0-2 (`fdm_jax.eval.locomotion`),
    0.08 m crossed 1 of 30, 0.12 m 18 and 0.16 m 19.
    """

    control_dt: float = 0.02
    period: float = 0.36
    swing_fraction: float = 0.4
    nominal_height: float = 0.50
    perceptive: bool = True
    swing_clearance: float = 0.11
    touchdown_depth: float = 0.0
    raibert_gain: float = 0.15
    centrifugal_gain: float = 0.5 * math.sqrt(0.5 / 9.81)
    velocity_integral_gain: float = 3.0
    velocity_integral_limit: tuple[float, float, float] = (0.4, 0.15, 0.3)
    max_accel: tuple[float, float, float] = (1.0, 1.0, 2.0)
    max_turn_accel: float = 0.5
    command_scale: tuple[float, float, float] = (1.7, 0.55, 1.5)
    roll_gain: float = 2.0
    roll_rate_gain: float = 0.1
    pitch_gain: float = 3.0
    pitch_rate_gain: float = 0.1
    attitude_feedback_limit: float = 0.2
    feedforward_ramp: float = 0.2
    mass: float = 50.0
    feedforward_fraction: float = 0.9
    gravity: float = 9.81
    kp: float = 150.0
    body_filter_time: float = 0.1
    max_pitch: float = 0.5
    terrain_fit_reach: float = 0.4
    terrain_fit_samples: int = 9
    foothold_shifts: tuple[float, ...] = (0.0, 0.04, -0.04, 0.08, -0.08, 0.12, -0.12)
    edge_radius: float = 0.06
    edge_tolerance: float = 0.03
    shank_reach: float = 0.16
    shank_tolerance: float = 0.03
    apex_margin: float = 0.04
    apex_samples: int = 12
    max_step_up: float = 0.3
    rise_end: float = 0.3
    forward_start: float = 0.15
    forward_end: float = 0.85
    descend_start: float = 0.5
    touchdown_latch: float = 0.7


def perceptive_config() -> TrotConfig:
    """``quadruped_scripted`` (and the trot under ``quadruped``'s policy): the foothold-aware trot that climbs
    stairs and ramps."""
    return TrotConfig()


def blind_config() -> TrotConfig:
    """``quadruped_quiet``: the same body with a blind, low-clearance trot for flat ground."""
    return TrotConfig(perceptive=False, swing_clearance=0.03)


@struct.dataclass
class TrotState:
    """Controller memory (single env).

    phase: [] gait phase in [0, 1).
    command: [3] acceleration-limited (vx, vy, yaw rate), heading frame.
    velocity_integral: [3] integral of the velocity error, same units as the command.
    feet_xy_heading: [4, 2] foot targets, heading frame, metres.
    feet_z_world: [4] foot-centre targets, world z, metres.
    liftoff_world: [4, 3] where each foot last lifted off.
    touchdown_world: [4, 3] each foot's planned touchdown point, foot centre, world.
    body_height: [] filtered base height target, world z.
    body_pitch: [] filtered base pitch target, rad.
    ground_z: [] blind ground estimate from the stance feet, world z.
    """

    phase: jnp.ndarray
    command: jnp.ndarray
    velocity_integral: jnp.ndarray
    feet_xy_heading: jnp.ndarray
    feet_z_world: jnp.ndarray
    liftoff_world: jnp.ndarray
    touchdown_world: jnp.ndarray
    body_height: jnp.ndarray
    body_pitch: jnp.ndarray
    ground_z: jnp.ndarray


def _cycloid(u):
    """Smooth 0 -> 1 over u in [0, 1] with zero slope at both ends."""
    u = jnp.clip(u, 0.0, 1.0)
    return u - jnp.sin(2 * jnp.pi * u) / (2 * jnp.pi)


def _base_pose(qpos: jnp.ndarray, qvel: jnp.ndarray):
    """Base pose and twist: (pos_world [3], rot [3,3], rpy [3], vel_heading [2], yaw_rate [], ang_vel_base [3])."""
    rot = rotation_from_quat(qpos[3:7])
    rpy = matrix_to_rpy(rot)
    vel_heading = rotate_2d(qvel[0:2], -rpy[2])
    yaw_rate = (rot @ qvel[3:6])[2]
    return qpos[0:3], rot, rpy, vel_heading, yaw_rate, qvel[3:6]


def _terrain_reader(cfg: TrotConfig, grid: HeightGrid, ground_z):
    """xy [..., 2] -> terrain z [...]: the height grid if perceptive, else flat ground at ``ground_z``."""
    if cfg.perceptive:
        return lambda xy: height_at(grid, xy)
    return lambda xy: jnp.full(xy.shape[:-1], ground_z)


def feasible_command(cfg: TrotConfig, command: jnp.ndarray) -> jnp.ndarray:
    """The closest command [3] (vx, vy, yaw rate) the trot can track without falling.

    As a learned locomotion policy saturates, the gait shrinks commands beyond its envelope towards zero,
    keeping their direction and curvature: turning at speed is capped at ``max_turn_accel`` (the
    centripetal acceleration |v| |yaw rate|, which topples the trot sideways), and the command's size
    relative to ``command_scale`` at 1. The recorded command stays the one given: what the robot does
    instead is for the forward dynamics model to learn.
    """
    speed = jnp.linalg.norm(command[0:2])
    turn = speed * jnp.abs(command[2])
    turn_scale = jnp.sqrt(jnp.minimum(1.0, cfg.max_turn_accel / jnp.maximum(turn, 1e-9)))
    size = jnp.linalg.norm(command / jnp.array(cfg.command_scale))
    return command * jnp.minimum(turn_scale, 1.0 / jnp.maximum(size, 1.0))


def pursued_command(cfg: TrotConfig, previous: jnp.ndarray, command: jnp.ndarray) -> jnp.ndarray:
    """Acceleration-limited feasible command: sudden command jumps otherwise topple the trot."""
    step = jnp.array(cfg.max_accel) * cfg.control_dt
    return previous + jnp.clip(feasible_command(cfg, command) - previous, -step, step)


def _leg_phases(cfg: TrotConfig, phase):
    """Local phase [4] of each leg and whether it swings [4] bool."""
    local = jnp.mod(phase + jnp.array(_LEG_PHASE_OFFSET), 1.0)
    return local, local < cfg.swing_fraction


def _body_targets(cfg: TrotConfig, terrain, base_xy: jnp.ndarray, yaw):
    """Unfiltered (height world z, pitch rad) targets from the terrain under the body: the base rides
    ``nominal_height`` over the mean terrain height along the heading and pitches with the line fitted to
    it, so the legs keep their nominal length on stairs and slopes and the body pitches before the feet
    get there."""
    along = jnp.linspace(-cfg.terrain_fit_reach, cfg.terrain_fit_reach, cfg.terrain_fit_samples)
    heading = jnp.array([jnp.cos(yaw), jnp.sin(yaw)])
    heights = terrain(base_xy + along[:, None] * heading)
    slope = jnp.sum(along * (heights - heights.mean())) / jnp.sum(along * along)
    pitch = jnp.clip(-jnp.arctan(slope), -cfg.max_pitch, cfg.max_pitch)
    return heights.mean() + cfg.nominal_height, pitch


def _foothold(cfg: TrotConfig, terrain, target_xy: jnp.ndarray, heading: jnp.ndarray, knee) -> jnp.ndarray:
    """Shift one raw foothold [2] along ``heading`` [2] to the smallest candidate clear of step edges.

    Clear means: the terrain within ``edge_radius`` along the heading varies by less than ``edge_tolerance``,
    and nothing within ``shank_reach`` on the shank's side of the foot (behind it for a knee that bends
    backwards, ``knee`` = -1) rises more than ``shank_tolerance`` above it. With no clear candidate the raw
    foothold is kept.
    """
    shifts = jnp.array(cfg.foothold_shifts)
    candidates = target_xy + shifts[:, None] * heading
    around = jnp.linspace(-cfg.edge_radius, cfg.edge_radius, 5)
    behind = knee * jnp.linspace(cfg.shank_reach / 4, cfg.shank_reach, 4)
    # One read of every point: the middle of `around` is the candidate itself (an offset of exactly 0).
    heights = terrain(candidates[:, None, :] + jnp.concatenate([around, behind])[None, :, None] * heading)
    h_around, h_behind, h_foot = heights[:, :5], heights[:, 5:], heights[:, 2]
    flat = (h_around.max(axis=1) - h_around.min(axis=1)) < cfg.edge_tolerance
    shank_clear = (h_behind.max(axis=1) - h_foot) < cfg.shank_tolerance
    clear = flat & shank_clear
    best = jnp.argmax(clear)  # candidates are ordered by |shift|: the first clear one is the smallest
    return jnp.where(clear.any(), candidates[best], target_xy)


def _touchdown_targets(cfg, geometry, terrain, state_cmd, vel_heading, base_xy, yaw, body_pitch, swing_left):
    """[4, 3] planned touchdown points (world) of the feet if they were to land in ``swing_left`` [4] seconds."""
    t_stance = (1.0 - cfg.swing_fraction) * cfg.period
    cmd_xy, cmd_yaw = state_cmd[0:2], state_cmd[2]
    pitched = geometry.nominal_feet_base @ rpy_to_matrix(0.0, body_pitch, 0.0).T
    nominal = rotate_2d(pitched[:, 0:2], cmd_yaw * t_stance / 2)
    centrifugal = cfg.centrifugal_gain * jnp.array([vel_heading[1], -vel_heading[0]]) * cmd_yaw
    offset = nominal + cmd_xy * t_stance / 2 + cfg.raibert_gain * (vel_heading - cmd_xy) + centrifugal
    yaw_td = yaw + cmd_yaw * swing_left
    base_td = base_xy + rotate_2d(cmd_xy * swing_left[:, None], yaw)
    raw_xy = base_td + rotate_2d(offset, yaw_td)
    heading = jnp.stack([jnp.cos(yaw_td), jnp.sin(yaw_td)], axis=-1)
    if cfg.perceptive:
        xy = jax.vmap(lambda t, h, k: _foothold(cfg, terrain, t, h, k))(raw_xy, heading, geometry.knees)
    else:
        xy = raw_xy
    z = terrain(xy) + geometry.foot_radius - cfg.touchdown_depth
    return jnp.concatenate([xy, z[:, None]], axis=-1)


def _swing_point(cfg: TrotConfig, geometry, terrain, liftoff: jnp.ndarray, target: jnp.ndarray, progress):
    """Foot-centre point [3] (world) at swing ``progress`` in [0, 1] from ``liftoff`` [3] to ``target`` [3].

    The foot rises first, moves forward only once it is up, and clears the highest terrain on the way
    (with margins at both ends) by ``swing_clearance``, but never rises more than ``max_step_up`` above the
    higher of its two ends.
    """
    delta = target[0:2] - liftoff[0:2]
    length = jnp.linalg.norm(delta) + 1e-6
    direction = delta / length
    along = jnp.linspace(-cfg.apex_margin, length + cfg.apex_margin, cfg.apex_samples)
    highest = terrain(liftoff[0:2] + along[:, None] * direction).max()
    apex = highest + geometry.foot_radius + cfg.swing_clearance
    apex = jnp.minimum(apex, jnp.minimum(liftoff[2], target[2]) + cfg.max_step_up)
    apex = jnp.maximum(apex, jnp.maximum(liftoff[2], target[2]))
    forward = _cycloid((progress - cfg.forward_start) / (cfg.forward_end - cfg.forward_start))
    rise = liftoff[2] + (apex - liftoff[2]) * _cycloid(progress / cfg.rise_end)
    fall = apex + (target[2] - apex) * _cycloid((progress - cfg.descend_start) / (1.0 - cfg.descend_start))
    z = jnp.where(progress < cfg.descend_start, rise, fall)
    return jnp.concatenate([liftoff[0:2] + forward * delta, z[None]])


def _stance_weights(cfg: TrotConfig, local, swinging):
    """[4] share of the body weight each leg should carry, ramped in and out over part of stance
    (switching the feed-forward abruptly kicks the body at touchdown)."""
    progress = (local - cfg.swing_fraction) / (1.0 - cfg.swing_fraction)
    ramp = jnp.minimum(progress / cfg.feedforward_ramp, (1.0 - progress) / cfg.feedforward_ramp)
    return jnp.where(swinging, 0.0, jnp.clip(ramp, 0.0, 1.0))


def _gravity_feedforward(cfg, geometry, joints, rot, feet_xy_base, weights):
    """[12] joint torques that make the stance legs carry the body's weight.

    The weight is shared by the lever rule: a foot's share (``weights`` [4] in [0, 1] times the inverse of its
    horizontal distance to the base centre, from ``feet_xy_base`` [4, 2]) is what statics gives for two feet
    either side of the centre, as in a trot; on stairs or slopes the nearer feet carry more.
    """
    lever = weights / (jnp.linalg.norm(feet_xy_base, axis=-1) + 0.05)
    share = lever / jnp.maximum(lever.sum(), 1e-6) * jnp.minimum(weights.sum(), 1.0)
    force = cfg.feedforward_fraction * cfg.mass * cfg.gravity * share
    push_base = -force[:, None] * rot[2][None, :]  # the foot pushes the ground down: world -z in base axes
    jac = legs_jacobian(geometry, joints)
    return jnp.einsum("lij,li->lj", jac, push_base).reshape(12)


def _legs_in_base(cfg, geometry, feet_world, base, rot, rpy, ang_vel_base, height_target, pitch_target,
                  stance_weight):
    """Foot targets [4, 3] in the base frame from world targets ``feet_world`` [4, 3].

    Stance legs are placed for the target base height, with two attitude feedbacks. Roll: the legs are
    placed for a base rolled past upright by the roll error (standing on a diagonal pair, only the feet's
    sideways pushes can right the body about that diagonal). Pitch: the front and hind legs lengthen and
    shorten with the pitch error (tilting the targets instead would also push every foot fore-aft by the
    error times the leg length). Swing legs follow their world-frame path seen from the actual base (seen
    from the target base they would stop short of the ground whenever the body rides high).
    ``stance_weight`` [4] in [0, 1] blends the two so that nothing jumps at touchdown.
    """
    limit = cfg.attitude_feedback_limit
    roll_cmd = jnp.clip(-cfg.roll_gain * (rpy[0] + cfg.roll_rate_gain * ang_vel_base[0]), -limit, limit)
    pitch_error = jnp.clip(rpy[1] - pitch_target + cfg.pitch_rate_gain * ang_vel_base[1], -limit, limit)
    stance = (feet_world - base.at[2].set(height_target)) @ rpy_to_matrix(roll_cmd, rpy[1], rpy[2])
    stance = stance.at[:, 2].add(-cfg.pitch_gain * pitch_error * geometry.hips[:, 0])
    swing = (feet_world - base) @ rot
    return stance_weight[:, None] * stance + (1.0 - stance_weight[:, None]) * swing


def trot_init(cfg: TrotConfig, geometry: QuadrupedGeometry, qpos: jnp.ndarray) -> TrotState:
    """Controller state for a robot standing at ``qpos`` [19] with its feet on the ground."""
    feet = measured_feet_world(geometry, qpos)
    yaw = matrix_to_rpy(rotation_from_quat(qpos[3:7]))[2]
    feet_z = feet[:, 2] - cfg.touchdown_depth
    return TrotState(
        phase=jnp.zeros(()),
        command=jnp.zeros(3),
        velocity_integral=jnp.zeros(3),
        feet_xy_heading=rotate_2d(feet[:, 0:2] - qpos[0:2], -yaw),
        feet_z_world=feet_z,
        liftoff_world=feet.at[:, 2].set(feet_z),
        touchdown_world=feet.at[:, 2].set(feet_z),
        body_height=qpos[2],
        body_pitch=jnp.zeros(()),
        ground_z=jnp.mean(feet[:, 2]) - geometry.foot_radius,
    )


def trot_step(cfg: TrotConfig, geometry: QuadrupedGeometry, state: TrotState, qpos: jnp.ndarray,
              qvel: jnp.ndarray, command: jnp.ndarray, grid: HeightGrid) -> tuple[TrotState, jnp.ndarray]:
    """One 50 Hz tick: (state, qpos [19], qvel [18], command [3] heading frame, grid) -> (state, ctrl [12]).

    ``ctrl`` are joint position targets (with the feed-forward folded in) for the next ``control_dt``.
    """
    dt = cfg.control_dt
    base, rot, rpy, vel_heading, yaw_rate, ang_vel_base = _base_pose(qpos, qvel)
    base_xy, yaw = base[0:2], rpy[2]
    cmd = pursued_command(cfg, state.command, command)

    measured = jnp.concatenate([vel_heading, yaw_rate[None]])
    limit = jnp.array(cfg.velocity_integral_limit)
    integral = jnp.clip(state.velocity_integral + cfg.velocity_integral_gain * (cmd - measured) * dt, -limit, limit)
    drive = cmd + integral

    _, swinging_before = _leg_phases(cfg, state.phase)
    phase = jnp.mod(state.phase + dt / cfg.period, 1.0)
    local, swinging = _leg_phases(cfg, phase)
    lifting = swinging & ~swinging_before
    landing = ~swinging & swinging_before

    alpha = dt / (cfg.body_filter_time + dt)
    feet_actual = measured_feet_world(geometry, qpos)
    stance_share = jnp.where(swinging, 0.0, 1.0)
    ground_seen = (jnp.sum(feet_actual[:, 2] * stance_share) / jnp.maximum(stance_share.sum(), 1.0)
                   - geometry.foot_radius)
    ground_z = state.ground_z + alpha * (ground_seen - state.ground_z)
    terrain = _terrain_reader(cfg, grid, ground_z)

    # Stance feet slide back in the heading frame with the commanded (plus integral) motion.
    stance_xy = rotate_2d(state.feet_xy_heading - drive[0:2] * dt, -drive[2] * dt)
    stance_world = jnp.concatenate([base_xy + rotate_2d(stance_xy, yaw), state.feet_z_world[:, None]], axis=-1)
    liftoff = jnp.where(lifting[:, None], feet_actual, state.liftoff_world)

    t_swing = cfg.swing_fraction * cfg.period
    progress = local / cfg.swing_fraction
    swing_left = jnp.clip(1.0 - progress, 0.0, 1.0) * t_swing
    planned = _touchdown_targets(cfg, geometry, terrain, cmd, vel_heading, base_xy, yaw, state.body_pitch,
                                 jnp.where(swinging, swing_left, 0.0))
    # Late in swing the foot is low: a re-planned foothold (a jump to another step) would drag it into a riser.
    latched = (swinging & (progress >= cfg.touchdown_latch)) | landing
    touchdown = jnp.where(latched[:, None], state.touchdown_world, planned)
    height_raw, pitch_raw = _body_targets(cfg, terrain, base_xy, yaw)
    body_height = state.body_height + alpha * (height_raw - state.body_height)
    body_pitch = state.body_pitch + alpha * (pitch_raw - state.body_pitch)
    swing_world = jax.vmap(lambda a, b, s: _swing_point(cfg, geometry, terrain, a, b, s))(
        liftoff, touchdown, jnp.clip(progress, 0.0, 1.0))
    # A foot that lands this tick lands on its planned touchdown point.
    swing_world = jnp.where(landing[:, None], touchdown, swing_world)
    moving = swinging | landing
    feet_world = jnp.where(moving[:, None], swing_world, stance_world)
    feet_xy_heading = rotate_2d(feet_world[:, 0:2] - base_xy, -yaw)

    weights = _stance_weights(cfg, local, swinging)
    feet_base = _legs_in_base(cfg, geometry, feet_world, base, rot, rpy, ang_vel_base, body_height, body_pitch,
                              weights)
    joints = legs_inverse(geometry, feet_base)

    feet_xy_level = rotate_2d(feet_world[:, 0:2] - base_xy, -yaw)
    ctrl = joints + _gravity_feedforward(cfg, geometry, joints, rot, feet_xy_level, weights) / cfg.kp

    new_state = TrotState(
        phase=phase, command=cmd, velocity_integral=integral, feet_xy_heading=feet_xy_heading,
        feet_z_world=feet_world[:, 2], liftoff_world=liftoff, touchdown_world=touchdown,
        body_height=body_height, body_pitch=body_pitch,
        ground_z=ground_z)
    return new_state, ctrl
