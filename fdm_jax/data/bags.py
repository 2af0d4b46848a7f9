"""`python -m fdm_jax import-bag`: a logged robot's ROS bag as a collection of training windows.

A bag (ROS 1 ``.bag`` or a ROS 2 directory, read with `rosbags`, no ROS install) provides, on the topics a
`BagSchema` names (docs/logged_data.md has the schema and the conventions):

- odometry (nav_msgs/Odometry): the base pose in the map frame and its twist in the base frame;
- velocity commands (geometry_msgs/TwistStamped, or Twist, stamped with the bag's receive time);
- joint states (sensor_msgs/JointState: position, velocity, effort) and joint targets (a JointState whose
  position, or for the wheeled platform velocity, is what the joint controllers were told);
- an elevation map (grid_map_msgs/GridMap, robot-centric or fixed, in the odometry's frame).

The streams are resampled on the simulator's control tick (records at dt = 0.02 s from the first tick
where odometry and joint states are both known): continuous signals interpolated linearly (the orientation
normalised), commands and targets held from their stamp on, exactly as a simulated record holds them (the
proprioception's command and actions are the ones in force during the tick before). Windows are then
selected and cut by the same functions as `collect` (`fdm_jax.data.windows`), with the height scan read from
the latest map at or before each window's start. A log holds no failure labels: every window is a safe one
(metadata ``safe_only``), as the paper's real data are. A window whose height scan reads an unknown
(NaN) map cell is dropped and counted; the lidar (Kim et al.'s input) treats unknown cells as free, as it
does the terrain outside a map.

A bag the importer cannot trust is refused with the topic and the time: a missing topic, a message of
another type, stamps that go back or repeat, a gap longer than `BagSchema.max_gap_s` in odometry, joint
states or targets, a NaN in a field, a joint missing from a JointState, a map in another frame. The
collection is built in a temporary directory and renamed when complete, so nothing half-written is left.
"""

from __future__ import annotations

import dataclasses
import pathlib
import shutil
from collections.abc import Callable
from typing import Literal

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import tyro

from fdm_jax.data import storage
from fdm_jax.data import windows as windows_lib
from fdm_jax.data.collect import package_versions, window_config
from fdm_jax.io import OutDir
from fdm_jax.robots import sensors
from fdm_jax.robots.platforms import PLATFORM_NAMES, Platform, Wheeled, get_platform
from fdm_jax.sim.env import CONTROL_DT
from fdm_jax.terrain.grid import World

# grid_map_msgs is not a core ROS package: its ROS 2 definitions, for bags that do not embed their types.
GRID_MAP_MSGS = {
    "grid_map_msgs/msg/GridMapInfo": "float64 resolution\nfloat64 length_x\nfloat64 length_y\n"
                                     "geometry_msgs/Pose pose\n",
    "grid_map_msgs/msg/GridMap": "std_msgs/Header header\ngrid_map_msgs/GridMapInfo info\nstring[] layers\n"
                                 "string[] basic_layers\nstd_msgs/Float32MultiArray[] data\n"
                                 "uint16 outer_start_index\nuint16 inner_start_index\n",
}


@dataclasses.dataclass(frozen=True)
class BagSchema:
    """Where a bag holds what a collection records: topic names, joint names, limits (docs/logged_data.md)."""

    odometry: str = "/odometry"
    """nav_msgs/Odometry: pose in the map frame (header.frame_id), twist in the base frame (child_frame_id)."""
    command: str = "/cmd_vel"
    """geometry_msgs/TwistStamped or Twist: the velocity command (linear.x, linear.y, angular.z), base frame."""
    joint_states: str = "/joint_states"
    """sensor_msgs/JointState: position (rad), velocity (rad/s) and effort (N m) of every joint."""
    joint_targets: str = "/joint_targets"
    """sensor_msgs/JointState: the joint controllers' targets, in position (legged platforms: rad) or in
    velocity (the wheeled platform: rad/s)."""
    elevation_map: str = "/elevation_map"
    """grid_map_msgs/GridMap in the odometry's frame, axis-aligned (elevation_mapping's map, or a fixed one)."""
    elevation_layer: str = "elevation"
    """The map's layer of terrain heights (m); NaN cells are unknown."""
    joint_names: tuple[str, ...] = ()
    """The bag's names of the platform's joints, in the platform's order (its MJCF's); empty: the MJCF's."""
    max_gap_s: float = 0.1
    """The longest gap (s) allowed between two odometry, joint-state or joint-target messages."""


class BagError(ValueError):
    """A bag the importer refuses; the message names the bag, the topic and the time."""


@dataclasses.dataclass(frozen=True)
class Stream:
    """One topic's messages in stamp order: stamps [M] int64 ns, each field [M, ...] float64."""

    topic: str
    stamps: np.ndarray
    fields: dict[str, np.ndarray]


@dataclasses.dataclass(frozen=True)
class ElevationMap:
    """A map message at its stamp (ns) as a world (rows y, columns x, as every grid here)."""

    stamp: int
    world: World


def bag_typestore():
    """ROS 2 (Humble) types plus grid_map_msgs: how a bag without embedded definitions is read."""
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg

    store = get_typestore(Stores.ROS2_HUMBLE)
    for name, text in GRID_MAP_MSGS.items():
        store.register(get_types_from_msg(text, name))
    return store


def platform_joint_names(platform: Platform) -> tuple[str, ...]:
    """The platform's actuated joints in qpos order (its MJCF's names, the free joint left out)."""
    model = mujoco.MjModel.from_xml_path(str(platform.mjcf_path))
    return tuple(model.joint(i).name for i in range(model.njnt) if model.jnt_type[i] != mujoco.mjtJoint.mjJNT_FREE)


def target_field(platform: Platform) -> Literal["position", "velocity"]:
    """The JointState field of a platform's joint targets: its controller's ctrl (wheel speeds or angles)."""
    return "velocity" if isinstance(platform.robot, Wheeled) else "position"


# ---------------------------------------------------------------------------------------------------
# Messages -> fields
# ---------------------------------------------------------------------------------------------------


def _stamp_ns(msg, bag_ns: int) -> int:
    """A message's header stamp (GridMap's in ROS 1 sits in info.header); the bag's time without a header."""
    header = getattr(msg, "header", None) or getattr(getattr(msg, "info", None), "header", None)
    return bag_ns if header is None else int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _vec(v) -> list[float]:
    return [v.x, v.y, v.z]


def odometry_fields(msg) -> dict[str, list[float]]:
    pose, twist = msg.pose.pose, msg.twist.twist
    q = pose.orientation
    return {"pos_world": _vec(pose.position), "quat_wxyz": [q.w, q.x, q.y, q.z],
            "lin_vel_base": _vec(twist.linear), "ang_vel_base": _vec(twist.angular)}


def command_fields(msg) -> dict[str, list[float]]:
    twist = getattr(msg, "twist", msg)  # TwistStamped or Twist
    return {"command": [twist.linear.x, twist.linear.y, twist.angular.z]}


def _by_name(msg, names: tuple[str, ...], field: str, fail: Callable[[str], BagError]) -> list[float]:
    values = list(getattr(msg, field))
    if len(values) != len(msg.name):
        raise fail(f"{field} holds {len(values)} values for {len(msg.name)} joint names")
    index = {name: k for k, name in enumerate(msg.name)}
    missing = [name for name in names if name not in index]
    if missing:
        raise fail(f"joint {missing[0]!r} is missing (the message names {', '.join(msg.name)}); map the "
                   "platform's joints with --schema.joint-names")
    return [values[index[name]] for name in names]


def world_from_grid_map(msg, layer: str, name: str) -> World:
    """A GridMap message's layer as a world: heights [ny, nx] with row = y, column = x.

    grid_map stores a layer as an Eigen column-major matrix [rows, cols] whose row index runs along -x and
    column index along -y (cell (0, 0) is the map's +x, +y corner), in a circular buffer starting at
    (outer_start_index, inner_start_index); the map is centred on info.pose.position.
    """
    if layer not in msg.layers:
        raise ValueError(f"no layer {layer!r} (the map has {', '.join(msg.layers)}); name it with "
                         "--schema.elevation-layer")
    array = msg.data[list(msg.layers).index(layer)]
    dims = {dim.label: dim.size for dim in array.layout.dim}
    if array.layout.dim[0].label != "column_index" or set(dims) != {"column_index", "row_index"}:
        raise ValueError(f"layer {layer!r} is laid out as {[d.label for d in array.layout.dim]}; grid_map "
                         "writes ['column_index', 'row_index'] (column-major)")
    rows, cols = dims["row_index"], dims["column_index"]
    matrix = np.asarray(array.data, np.float32).reshape(cols, rows).T  # column-major -> [rows, cols]
    matrix = np.roll(matrix, (-msg.outer_start_index, -msg.inner_start_index), axis=(0, 1))
    info = msg.info
    q = info.pose.orientation
    if abs(q.x) > 1e-6 or abs(q.y) > 1e-6 or abs(q.z) > 1e-6:
        raise ValueError("the map is rotated in its frame; grid_map maps are axis-aligned (identity orientation)")
    res = float(info.resolution)
    origin = (info.pose.position.x - info.length_x / 2 + res / 2, info.pose.position.y - info.length_y / 2 + res / 2)
    return World.from_heights(matrix[::-1, ::-1].T, res, origin=origin, name=name)


# ---------------------------------------------------------------------------------------------------
# Reading and checking
# ---------------------------------------------------------------------------------------------------

_TYPES = {
    "odometry": ("nav_msgs/msg/Odometry",),
    "command": ("geometry_msgs/msg/TwistStamped", "geometry_msgs/msg/Twist"),
    "joint_states": ("sensor_msgs/msg/JointState",),
    "joint_targets": ("sensor_msgs/msg/JointState",),
    "elevation_map": ("grid_map_msgs/msg/GridMap",),
}
# Streams a robot publishes at a fixed rate: a longer gap means lost data. Commands and maps are held.
_GAP_CHECKED = ("odometry", "joint_states", "joint_targets")


def _fail(bag: pathlib.Path, topic: str, stamp: int, start: int, what: str) -> BagError:
    return BagError(f"{bag}: {topic} at {(stamp - start) * 1e-9:.3f} s into the bag (stamp {stamp} ns): {what}")


def check_stamps(bag: pathlib.Path, stream: Stream, start: int, max_gap_s: float | None) -> None:
    """Refuses stamps that go back or repeat and, given max_gap_s, gaps longer than it."""
    stamps = stream.stamps
    step = np.diff(stamps)
    if np.any(step <= 0):
        k = int(np.argmax(step <= 0)) + 1
        what = "repeats the stamp of the message before" if step[k - 1] == 0 else \
            f"comes {-step[k - 1] * 1e-9:.3f} s before the message before it"
        raise _fail(bag, stream.topic, int(stamps[k]), start, f"message {k} {what}: stamps must increase")
    if max_gap_s is not None and np.any(step > max_gap_s * 1e9):
        k = int(np.argmax(step > max_gap_s * 1e9))
        raise _fail(bag, stream.topic, int(stamps[k]), start,
                    f"no message for {step[k] * 1e-9:.3f} s after this one (longer than --schema.max-gap-s "
                    f"{max_gap_s:g}); split the log at the gap and import the pieces")


def _open(bag: pathlib.Path):
    """An open rosbags AnyReader of the bag (close it), its types from the bag or else `bag_typestore`."""
    from rosbags.highlevel import AnyReader, AnyReaderError

    try:
        reader = AnyReader([bag], default_typestore=bag_typestore())
        reader.open()
    except (AnyReaderError, FileNotFoundError) as err:
        raise BagError(f"{bag} is not a ROS bag ({err}): pass a ROS 1 .bag file or a ROS 2 bag directory (with "
                       "its metadata.yaml)") from None
    return reader


def _check_topics(bag: pathlib.Path, present: dict[str, str], topics: dict[str, str]) -> None:
    """Every schema topic is in the bag (present: topic -> message type) with a type it may have."""
    for kind, topic in topics.items():
        if topic not in present:
            raise BagError(f"{bag} has no topic {topic} ({kind}: {' or '.join(_TYPES[kind])}); its topics: "
                           f"{', '.join(sorted(present)) or 'none'}. Name the right one with "
                           f"--schema.{kind.replace('_', '-')}")
        if present[topic] not in _TYPES[kind]:
            raise BagError(f"{bag}: {topic} holds {present[topic]}, not {' or '.join(_TYPES[kind])} ({kind})")


def _message_fields(kind: str, msg, schema: BagSchema, joint_names: tuple[str, ...], targets: str, name: str,
                    fail: Callable[[str], BagError]) -> tuple[str | None, dict[str, list[float]], World | None]:
    """(frame id or None, fields, the map's world or None) of one message of a schema topic."""
    if kind == "elevation_map":
        try:
            world = world_from_grid_map(msg, schema.elevation_layer, name)
        except ValueError as err:
            raise fail(str(err)) from None
        return (getattr(msg, "header", None) or msg.info.header).frame_id, {}, world
    if kind == "odometry":
        return msg.header.frame_id, odometry_fields(msg), None
    if kind == "command":
        return None, command_fields(msg), None
    names = ("position", "velocity", "effort") if kind == "joint_states" else (targets,)
    return None, {field: _by_name(msg, joint_names, field, fail) for field in names}, None


def read_bag(bag: pathlib.Path, schema: BagSchema, joint_names: tuple[str, ...], targets: str
             ) -> tuple[dict[str, Stream], list[ElevationMap]]:
    """The schema's streams of a bag (keys as `_TYPES`, without the map) and its maps, checked."""
    topics = {kind: getattr(schema, kind) for kind in _TYPES}
    kind_of = {topic: kind for kind, topic in topics.items()}
    values: dict[str, list[dict]] = {kind: [] for kind in _TYPES}
    stamps: dict[str, list[int]] = {kind: [] for kind in _TYPES}
    maps: list[ElevationMap] = []
    frames: dict[str, str] = {}
    reader = _open(bag)
    try:
        start = reader.start_time
        _check_topics(bag, {c.topic: c.msgtype for c in reader.connections}, topics)
        for connection, bag_ns, raw in reader.messages(connections=[c for c in reader.connections
                                                                    if c.topic in kind_of]):
            msg = reader.deserialize(raw, connection.msgtype)
            kind, stamp = kind_of[connection.topic], _stamp_ns(msg, bag_ns)

            def fail(what, topic=connection.topic, stamp=stamp):
                return _fail(bag, topic, stamp, start, what)

            frame, fields, world = _message_fields(kind, msg, schema, joint_names, targets, f"bag:{bag.name}", fail)
            if frame is not None and frames.setdefault(kind, frame) != frame:
                raise fail(f"frame {frame!r} where earlier messages were in {frames[kind]!r}")
            for field, value in fields.items():
                if not np.all(np.isfinite(value)):
                    raise fail(f"{field} holds NaN or inf")
            if world is not None:
                maps.append(ElevationMap(stamp, world))
            stamps[kind].append(stamp)
            values[kind].append(fields)
    finally:
        reader.close()
    for kind, topic in topics.items():
        if not stamps[kind]:
            raise BagError(f"{bag}: {topic} ({kind}) holds no messages")
    if frames["elevation_map"] != frames["odometry"]:
        raise _fail(bag, topics["elevation_map"], maps[0].stamp, start,
                    f"the map is in frame {frames['elevation_map']!r}, the odometry's pose in "
                    f"{frames['odometry']!r}: record the map in the odometry's frame")
    streams = {kind: Stream(topics[kind], np.asarray(stamps[kind], np.int64),
                            {field: np.asarray([v[field] for v in values[kind]], np.float64) for field in values[kind][0]})
               for kind in _TYPES}
    for kind, stream in streams.items():
        check_stamps(bag, stream, start, schema.max_gap_s if kind in _GAP_CHECKED else None)
    del streams["elevation_map"]
    return streams, maps


# ---------------------------------------------------------------------------------------------------
# Streams -> records on the control tick
# ---------------------------------------------------------------------------------------------------


def interpolate(stamps: np.ndarray, values: np.ndarray, ticks: np.ndarray) -> np.ndarray:
    """Linear interpolation of values [M, ...] stamped [M] ns at ticks [T] ns within the stamps' span; a tick
    on a stamp reads that message's values exactly."""
    x = (ticks - stamps[0]).astype(np.float64)
    xp = (stamps - stamps[0]).astype(np.float64)
    j = np.clip(np.searchsorted(xp, x, side="right") - 1, 0, max(len(xp) - 2, 0))
    k = np.minimum(j + 1, len(xp) - 1)
    w = np.where(k > j, (x - xp[j]) / np.where(k > j, xp[k] - xp[j], 1.0), 0.0)
    w = w.reshape((-1,) + (1,) * (values.ndim - 1))
    return (1.0 - w) * values[j] + w * values[k]


def interpolate_quat(stamps: np.ndarray, quat: np.ndarray, ticks: np.ndarray) -> np.ndarray:
    """Normalised linear interpolation of unit quaternions [M, 4], each made to agree in sign with the one
    before (q and -q are the same rotation)."""
    quat = quat.copy()
    for m in range(1, len(quat)):
        if np.dot(quat[m], quat[m - 1]) < 0:
            quat[m] = -quat[m]
    q = interpolate(stamps, quat, ticks)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def held(stamps: np.ndarray, values: np.ndarray, ticks: np.ndarray, strictly_before: bool = False) -> np.ndarray:
    """The latest message's values at or (strictly_before) before each tick; zeros before the first."""
    j = np.searchsorted(stamps, ticks, side="left" if strictly_before else "right") - 1
    out = values[np.clip(j, 0, None)]
    return np.where((j >= 0).reshape((-1,) + (1,) * (values.ndim - 1)), out, 0.0)


def tick_grid(streams: dict[str, Stream], dt: float) -> np.ndarray:
    """Control ticks [T] ns from the first instant odometry and joint states are both known to the last."""
    first = max(int(streams[k].stamps[0]) for k in ("odometry", "joint_states"))
    last = min(int(streams[k].stamps[-1]) for k in ("odometry", "joint_states"))
    step = int(round(dt * 1e9))
    return np.arange(first, last + 1, step, dtype=np.int64)


def bag_records(streams: dict[str, Stream], platform: Platform, dt: float = CONTROL_DT) -> tuple[dict, np.ndarray]:
    """The trajectory of one env [1, T, ...] as `Simulator.run` returns it, and its ticks [T] ns.

    Per tick t: pose, twist and joint states interpolated at t; `command` the command in force from t;
    the proprioception's command the one in force during the tick before (latest strictly before t), its
    actions the targets in force during the ticks before (latest strictly before t and before t - dt);
    energy from the measured efforts. No failures (a log has no labels), one episode, valid throughout.
    """
    ticks = tick_grid(streams, dt)
    odom, joints, cmd, targets = (streams[k] for k in ("odometry", "joint_states", "command", "joint_targets"))
    pos = interpolate(odom.stamps, odom.fields["pos_world"], ticks)
    quat = interpolate_quat(odom.stamps, odom.fields["quat_wxyz"], ticks)
    lin_vel, ang_vel = (interpolate(odom.stamps, odom.fields[k], ticks) for k in ("lin_vel_base", "ang_vel_base"))
    joint_pos, joint_vel, effort = (interpolate(joints.stamps, joints.fields[k], ticks)
                                    for k in ("position", "velocity", "effort"))
    target = next(iter(targets.fields.values()))
    step = int(round(dt * 1e9))
    inputs = {
        "command": held(cmd.stamps, cmd.fields["command"], ticks, strictly_before=True),
        "last_action": held(targets.stamps, target, ticks, strictly_before=True),
        "prev_action": held(targets.stamps, target, ticks - step, strictly_before=True),
    }

    def one(pos, quat, lin_vel, ang_vel, joint_pos, joint_vel, effort, command, last_action, prev_action):
        # The simulator's own definitions: yaw and gravity from the quaternion, the platform's joint
        # readings (the wheeled robot wraps its wheel angles), the energy proxy.
        qpos = jnp.concatenate([pos, quat, joint_pos])
        qvel = jnp.concatenate([lin_vel, ang_vel, joint_vel])
        base = sensors.base_kinematics(qpos, qvel).replace(lin_vel_base=lin_vel, ang_vel_base=ang_vel)
        proprio = sensors.proprioception(base, platform.joint_positions(qpos), platform.joint_velocities(qvel),
                                         command, last_action, prev_action)
        return base.yaw, proprio, sensors.energy(effort)

    as32 = [jnp.asarray(a, jnp.float32) for a in (pos, quat, lin_vel, ang_vel, joint_pos, joint_vel, effort,
                                                  inputs["command"], inputs["last_action"], inputs["prev_action"])]
    yaw, proprio, energy = jax.vmap(one)(*as32)
    n = len(ticks)
    traj = {
        "pos_world": pos.astype(np.float32), "yaw": np.asarray(yaw), "proprio": np.asarray(proprio),
        "energy": np.asarray(energy), "base_vel": np.concatenate([lin_vel, ang_vel], -1).astype(np.float32),
        "command": held(cmd.stamps, cmd.fields["command"], ticks).astype(np.float32),
        "failed": np.zeros(n, bool), "valid": np.ones(n, bool), "unstable": np.zeros(n, bool),
        "collision": np.zeros(n, bool), "episode": np.zeros(n, np.int32),
    }
    return {name: value[None] for name, value in traj.items()}, ticks


def sense_with_maps(maps: list[ElevationMap], map_of: np.ndarray, pos_world: np.ndarray, yaw: np.ndarray,
                    sensing: windows_lib.SensingConfig) -> dict[str, np.ndarray]:
    """`sense_windows` for windows [M] each reading its own map (map_of [M] index into maps)."""
    out = {"height_scan": np.zeros((len(yaw),) + sensing.height_scan.shape, np.float32),
           "lidar": np.zeros((len(yaw), sensing.lidar.n_rays), np.float32)}
    for k in np.unique(map_of):
        rows = np.flatnonzero(map_of == k)
        sensed = windows_lib.sense_windows(maps[k].world.grid(), pos_world[rows], yaw[rows], sensing)
        for name, value in sensed.items():
            out[name][rows] = value
    return out


# ---------------------------------------------------------------------------------------------------
# The command
# ---------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ImportBagArgs:
    """Import a logged robot's ROS bag (ROS 1 .bag or ROS 2 directory) as a collection of training windows."""

    bag: tyro.conf.Positional[pathlib.Path]
    """The bag: a ROS 1 .bag file or a ROS 2 bag directory."""
    out: OutDir
    """The new collection; refused if it exists, unless --overwrite."""
    platform: Literal[PLATFORM_NAMES] = "quadruped"
    """The platform the log is of: its proprioception layout and joints."""
    schema: BagSchema = BagSchema()
    """Topics, joint names and limits (docs/logged_data.md)."""
    windows_per_env_s: float = windows_lib.WindowConfig.windows_per_env_s
    """Random windows drawn per logged second, >= 0."""
    seed: int = 0
    """Seeds the window selection."""
    segment_s: float = 60.0
    """Windows starting in the same segment of this many seconds share an env_id: one log is one robot, so
    the intervals that resample whole envs resample segments of it instead."""
    overwrite: bool = False
    """Replace an existing collection at --out."""


def import_bag(args: ImportBagArgs) -> tuple[dict[str, np.ndarray], World, dict]:
    """(windows, the stored world, metadata) of a bag: see the module docstring."""
    if not 0 <= args.windows_per_env_s < float("inf"):
        raise ValueError(f"--windows-per-env-s must be >= 0, got {args.windows_per_env_s}")
    if not args.segment_s > 0:
        raise ValueError(f"--segment-s must be positive, got {args.segment_s}")
    if not args.bag.exists():
        raise FileNotFoundError(f"no bag at {args.bag}: pass a ROS 1 .bag file or a ROS 2 bag directory")
    topics = [getattr(args.schema, kind) for kind in _TYPES]
    if len(set(topics)) != len(topics):
        raise ValueError(f"--schema names one topic for two streams ({', '.join(topics)}): each stream has its own")
    platform = get_platform(args.platform)
    joint_names = args.schema.joint_names or platform_joint_names(platform)
    if len(joint_names) != platform.n_joints:
        raise ValueError(f"--schema.joint-names names {len(joint_names)} joints; platform {args.platform} has "
                         f"{platform.n_joints} ({', '.join(platform_joint_names(platform))})")
    streams, maps = read_bag(args.bag, args.schema, tuple(joint_names), target_field(platform))
    cfg = window_config(args.windows_per_env_s)
    traj, ticks = bag_records(streams, platform, cfg.dt)
    if len(ticks) < cfg.min_records:
        raise BagError(f"{args.bag}: odometry and joint states overlap for {(len(ticks) - 1) * cfg.dt:.2f} s; a "
                       f"window needs {(cfg.min_records - 1) * cfg.dt:.2f} s")
    env, t0 = windows_lib.select_windows(traj, cfg, np.random.default_rng([args.seed, 0]))
    windows = windows_lib.cut_windows(traj, env, t0, cfg)
    windows["env_id"] = (t0 // int(round(args.segment_s / cfg.dt))).astype(np.int32)
    map_stamps = np.asarray([m.stamp for m in maps], np.int64)
    map_of = np.searchsorted(map_stamps, ticks[t0], side="right") - 1
    has_map = map_of >= 0
    windows = {name: value[has_map] for name, value in windows.items()}
    sensed = sense_with_maps(maps, map_of[has_map], traj["pos_world"][0, t0[has_map]], traj["yaw"][0, t0[has_map]],
                             windows_lib.SensingConfig())
    known = np.all(np.isfinite(sensed["height_scan"]), axis=(1, 2))
    windows = {name: value[known] for name, value in {**windows, **sensed}.items()}
    metadata = {
        "platform": args.platform, "world": f"bag:{args.bag.name}", "seed": args.seed, "backend": "bag",
        "bag": str(args.bag.resolve()), "schema": dataclasses.asdict(args.schema) | {"joint_names": list(joint_names)},
        "envs": 1, "segment_s": args.segment_s, "seconds": (len(ticks) - 1) * cfg.dt,
        "windows_per_env_s": args.windows_per_env_s,
        "safe_only": True, "reality": [], "maps": len(maps),
        "windows_without_map": int((~has_map).sum()), "windows_on_unknown_cells": int((~known).sum()),
        "records_per_env": len(ticks), "proprio_dim": int(traj["proprio"].shape[-1]), "dt": cfg.dt,
        "history_stride": cfg.history_stride, "window_config": dataclasses.asdict(cfg),
        "versions": package_versions(),
    }
    return windows, maps[-1].world, metadata


def import_bag_main(args: ImportBagArgs) -> dict:
    """Imports the bag into --out (written beside it, renamed when complete); returns the metadata."""
    out = args.out
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        if not args.overwrite:
            raise FileExistsError(f"{out} exists; pass --overwrite to replace it")
        if not storage.is_collection(out):
            raise FileExistsError(f"{out} exists and is not a fdm_jax collection; refusing to delete it")
    windows, world, metadata = import_bag(args)
    if not len(windows["t0"]):
        raise BagError(f"{args.bag} gives no windows ({metadata['seconds']:.1f} s logged, "
                       f"{metadata['windows_without_map']} before the first map, "
                       f"{metadata['windows_on_unknown_cells']} on unknown map cells)")
    building = out.with_name(out.name + ".import-partial")
    shutil.rmtree(building, ignore_errors=True)
    metadata = storage.write_collection(building, world, windows, metadata)
    if out.exists():
        shutil.rmtree(out)
    building.rename(out)
    print(f"imported {args.bag}: {metadata['seconds']:.1f} s of {args.platform} -> {metadata['windows']} windows "
          f"in {out} ({metadata['windows_on_unknown_cells']} dropped on unknown map cells, "
          f"{metadata['windows_without_map']} before the first map)")
    return metadata
