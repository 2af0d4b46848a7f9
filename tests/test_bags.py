"""import-bag: a bag written with rosbags' writer from a simulated trajectory imports to the windows `collect`
cuts from that trajectory; grid_map's layout round-trips; bad bags are refused naming the topic and time,
leaving nothing behind."""

import dataclasses

import jax
import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from fdm_jax.data import bags as B
from fdm_jax.data import collect as C
from fdm_jax.data import open_dataset
from fdm_jax.data import windows as W
from fdm_jax.data.recut import RecutArgs, recut_main
from fdm_jax.robots import get_platform
from fdm_jax.sim.rollout import Simulator, stack_records
from fdm_jax.terrain.grid import World

T0_NS = 1_700_000_000_000_000_000
DT_NS = 20_000_000
SEED = 3


def _terrain() -> World:
    """Gentle slopes, different along x and y, so a mirrored or transposed map would change the scans."""
    res, n = 0.1, 300
    x = -15.0 + res * np.arange(n)
    xx, yy = np.meshgrid(x, x)
    heights = 0.08 * np.sin(0.4 * xx + 0.3) * np.cos(0.25 * yy) + 0.01 * xx + 0.02 * yy
    return World.from_heights(heights, res, name="slopes")


@pytest.fixture(scope="module")
def log():
    """One quadruped walking 12 s under commands held 0.5 s, with what a robot logs at every tick: its
    records, qpos/qvel, the joint targets of each tick and the servo torques."""
    world = _terrain()
    sim = Simulator("quadruped_scripted", world, backend="mujoco")
    rng = np.random.default_rng(0)
    n_ticks = 600
    held = rng.uniform([-0.2, -0.3, -0.6], [0.9, 0.3, 0.6], size=(n_ticks // 25, 3)).astype(np.float32)
    commands = np.repeat(held, 25, axis=0)[:, None, :]  # [T, 1, 3]
    phys, state = sim.initial(*sim.standing(np.zeros((1, 2)), np.zeros(1)))
    records, states, ctrls = [jax.tree.map(np.asarray, state.record)], [sim.backend.qpos_qvel(phys)], []
    for t in range(n_ticks):
        phys, state = sim.host_tick(phys, state, commands[t])
        records.append(jax.tree.map(np.asarray, state.record))
        states.append(sim.backend.qpos_qvel(phys))
        ctrls.append(np.asarray(state.last_action[0]))
    traj = stack_records(records, commands)
    qpos = np.stack([np.asarray(q[0], np.float32) for q, _ in states])
    qvel = np.stack([np.asarray(v[0], np.float32) for _, v in states])
    ctrl = np.stack(ctrls)
    platform = get_platform("quadruped_scripted")
    last = np.concatenate([np.zeros((1, 12), np.float32), ctrl])  # the action record t was measured under
    torque = np.asarray(jax.vmap(platform.joint_torque)(last, qpos, qvel))
    assert not traj["failed"].any() and traj["valid"].all()
    return {"world": world, "traj": traj, "qpos": qpos, "qvel": qvel, "ctrl": ctrl, "torque": torque,
            "commands": commands[:, 0], "names": B.platform_joint_names(platform)}


def _has_field(store, msgtype: str, name: str) -> bool:
    return name in {f.name for f in dataclasses.fields(store.types[msgtype])}


def _header(store, stamp: int, frame: str = "odom"):
    """A header in the store's ROS version (ROS 1's has a sequence number first)."""
    t = store.types
    time = t["builtin_interfaces/msg/Time"](stamp // 10**9, stamp % 10**9)
    seq = (0,) if _has_field(store, "std_msgs/msg/Header", "seq") else ()
    return t["std_msgs/msg/Header"](*seq, time, frame)


def _vector(store, v):
    return store.types["geometry_msgs/msg/Vector3"](*map(float, v))


def grid_map_message(store, world: World, stamp: int, start=(0, 0), frame="odom"):
    """The world as grid_map publishes it: rows along -x, columns along -y, column-major, in a circular
    buffer starting at `start`."""
    t = store.types
    res = world.resolution
    ny, nx = world.heights.shape
    matrix = np.roll(world.heights.T[::-1, ::-1], start, axis=(0, 1))  # [rows = nx, cols = ny]
    dims = [t["std_msgs/msg/MultiArrayDimension"]("column_index", ny, nx * ny),
            t["std_msgs/msg/MultiArrayDimension"]("row_index", nx, nx)]
    data = t["std_msgs/msg/Float32MultiArray"](t["std_msgs/msg/MultiArrayLayout"](dims, 0),
                                               np.asarray(matrix.flatten(order="F"), np.float32))
    centre = t["geometry_msgs/msg/Point"](world.origin[0] + (nx - 1) * res / 2, world.origin[1] + (ny - 1) * res / 2,
                                          0.0)
    pose = t["geometry_msgs/msg/Pose"](centre, t["geometry_msgs/msg/Quaternion"](0.0, 0.0, 0.0, 1.0))
    if _has_field(store, "grid_map_msgs/msg/GridMapInfo", "header"):  # ROS 1: the header sits in the info
        info = t["grid_map_msgs/msg/GridMapInfo"](_header(store, stamp, frame), res, nx * res, ny * res, pose)
        return t["grid_map_msgs/msg/GridMap"](info, ["elevation"], [], [data], *start)
    info = t["grid_map_msgs/msg/GridMapInfo"](res, nx * res, ny * res, pose)
    return t["grid_map_msgs/msg/GridMap"](_header(store, stamp, frame), info, ["elevation"], [], [data], *start)


def log_messages(store, log, ticks=None) -> list[tuple[str, str, int, object]]:
    """(topic, type, stamp, message) of the log, in stamp order: odometry and joint states at every record,
    the joint targets of every tick, a command whenever it changes, one map."""
    t = store.types
    traj, names = log["traj"], list(log["names"])
    n = len(log["qpos"]) if ticks is None else ticks
    out = [("/elevation_map", "grid_map_msgs/msg/GridMap", T0_NS, grid_map_message(store, log["world"], T0_NS))]
    for k in range(n):
        stamp = T0_NS + k * DT_NS
        w, x, y, z = map(float, log["qpos"][k, 3:7])
        pose = t["geometry_msgs/msg/Pose"](t["geometry_msgs/msg/Point"](*map(float, traj["pos_world"][0, k])),
                                           t["geometry_msgs/msg/Quaternion"](x, y, z, w))
        twist = t["geometry_msgs/msg/Twist"](_vector(store, traj["base_vel"][0, k, :3]),
                                             _vector(store, traj["base_vel"][0, k, 3:]))
        odom = t["nav_msgs/msg/Odometry"](_header(store, stamp), "base",
                                          t["geometry_msgs/msg/PoseWithCovariance"](pose, np.zeros(36)),
                                          t["geometry_msgs/msg/TwistWithCovariance"](twist, np.zeros(36)))
        out.append(("/odometry", "nav_msgs/msg/Odometry", stamp, odom))
        joints = t["sensor_msgs/msg/JointState"](_header(store, stamp, ""), names,
                                                 log["qpos"][k, 7:].astype(np.float64),
                                                 log["qvel"][k, 6:].astype(np.float64),
                                                 log["torque"][k].astype(np.float64))
        out.append(("/joint_states", "sensor_msgs/msg/JointState", stamp, joints))
        if k < len(log["ctrl"]):
            targets = t["sensor_msgs/msg/JointState"](_header(store, stamp, ""), names,
                                                      log["ctrl"][k].astype(np.float64), np.zeros(0), np.zeros(0))
            out.append(("/joint_targets", "sensor_msgs/msg/JointState", stamp, targets))
        if k < len(log["commands"]) and (k == 0 or np.any(log["commands"][k] != log["commands"][k - 1])):
            c = log["commands"][k]
            cmd = t["geometry_msgs/msg/TwistStamped"](_header(store, stamp, "base"), t["geometry_msgs/msg/Twist"](
                _vector(store, (c[0], c[1], 0.0)), _vector(store, (0.0, 0.0, c[2]))))
            out.append(("/cmd_vel", "geometry_msgs/msg/TwistStamped", stamp, cmd))
    return out


def write_bag(path, messages, store, ros1: bool = False) -> None:
    """A ROS 2 bag directory (ROS 1: a .bag file) of (topic, type, stamp, message) with rosbags' writer."""
    serialize = store.serialize_ros1 if ros1 else store.serialize_cdr
    with (Writer1(path) if ros1 else Writer(path, version=9)) as writer:
        connections = {}
        for topic, msgtype, stamp, msg in messages:
            if topic not in connections:
                connections[topic] = writer.add_connection(topic, msgtype, typestore=store)
            writer.write(connections[topic], stamp, serialize(msg, msgtype))


def ros1_typestore():
    """ROS 1 (Noetic) types plus grid_map_msgs' ROS 1 definitions (GridMapInfo holds the header)."""
    store = get_typestore(Stores.ROS1_NOETIC)
    store.register(get_types_from_msg("std_msgs/Header header\nfloat64 resolution\nfloat64 length_x\n"
                                      "float64 length_y\ngeometry_msgs/Pose pose\n", "grid_map_msgs/msg/GridMapInfo"))
    store.register(get_types_from_msg("grid_map_msgs/GridMapInfo info\nstring[] layers\nstring[] basic_layers\n"
                                      "std_msgs/Float32MultiArray[] data\nuint16 outer_start_index\n"
                                      "uint16 inner_start_index\n", "grid_map_msgs/msg/GridMap"))
    return store


@pytest.fixture(scope="module")
def store():
    return B.bag_typestore()


def test_grid_map_layout_round_trips(store):
    rng = np.random.default_rng(1)
    world = World.from_heights(rng.normal(size=(7, 11)), 0.25, origin=(-3.0, 2.0))
    for start in ((0, 0), (3, 5)):
        msg = grid_map_message(store, world, T0_NS, start=start)
        back = B.world_from_grid_map(msg, "elevation", "map")
        np.testing.assert_array_equal(back.heights, world.heights)
        np.testing.assert_allclose(back.origin, world.origin, atol=1e-12)
        assert back.resolution == world.resolution
    with pytest.raises(ValueError, match="no layer 'height'"):
        B.world_from_grid_map(msg, "height", "map")


def test_imported_windows_equal_the_collected_ones(log, store, tmp_path):
    bag = tmp_path / "walk"
    write_bag(bag, log_messages(store, log), store)
    out = tmp_path / "imported"
    metadata = B.import_bag_main(B.ImportBagArgs(bag=bag, out=out, platform="quadruped_scripted", seed=SEED,
                                                 windows_per_env_s=2.0))

    # The records the importer rebuilds are the simulator's (record 0 lacks the tick before it).
    streams, _ = B.read_bag(bag, B.BagSchema(), log["names"], "position")
    records, ticks = B.bag_records(streams, get_platform("quadruped_scripted"))
    assert records["pos_world"].shape == log["traj"]["pos_world"].shape and ticks[0] == T0_NS
    for name in ("pos_world", "yaw", "proprio", "energy", "base_vel", "command"):
        np.testing.assert_allclose(records[name][:, 1:], log["traj"][name][:, 1:], atol=2e-5, rtol=1e-5,
                                   err_msg=name)

    expected = C.batch_windows(log["traj"], log["world"], 0, np.random.default_rng([SEED, 0]), C.window_config(2.0),
                               W.SensingConfig(), safe_only=True)
    ds = open_dataset(out)
    got = ds[np.arange(len(ds))]
    assert metadata["windows"] == len(expected["t0"]) > 10 and set(got) == set(expected)
    assert ds.metadata["safe_only"] and ds.metadata["platform"] == "quadruped_scripted" and ds.metadata["maps"] == 1
    for name, value in expected.items():
        if value.dtype.kind in "biu":
            np.testing.assert_array_equal(got[name], value, err_msg=name)
        else:
            np.testing.assert_allclose(got[name], value, atol=2e-5, rtol=1e-5, err_msg=name)
    assert not list(tmp_path.glob("*.import-partial"))
    with pytest.raises(ValueError, match="was imported from the bag .* import the bag again"):
        recut_main(RecutArgs(data=out, out=tmp_path / "recut"))
    windows, _, _ = B.import_bag(B.ImportBagArgs(bag=bag, out=tmp_path / "segments", seed=SEED,
                                                 windows_per_env_s=2.0, segment_s=2.0))
    np.testing.assert_array_equal(windows["env_id"], windows["t0"] // 100)  # 2 s segments of 100 ticks


def test_a_ros1_bag_reads_as_its_ros2_twin(log, store, tmp_path):
    ros1 = ros1_typestore()
    write_bag(tmp_path / "walk.bag", log_messages(ros1, log, ticks=100), ros1, ros1=True)
    write_bag(tmp_path / "walk", log_messages(store, log, ticks=100), store)
    (streams1, maps1), (streams2, maps2) = (B.read_bag(path, B.BagSchema(), log["names"], "position")
                                            for path in (tmp_path / "walk.bag", tmp_path / "walk"))
    assert streams1.keys() == streams2.keys() and len(maps1) == len(maps2) == 1
    for kind, stream in streams1.items():
        np.testing.assert_array_equal(stream.stamps, streams2[kind].stamps)
        for field, value in stream.fields.items():
            np.testing.assert_array_equal(value, streams2[kind].fields[field], err_msg=f"{kind}.{field}")
    np.testing.assert_array_equal(maps1[0].world.heights, maps2[0].world.heights)


def _refused(tmp_path, store, messages, match):
    bag = tmp_path / "bad"
    write_bag(bag, messages, store)
    out = tmp_path / "out"
    with pytest.raises(B.BagError, match=match):
        B.import_bag_main(B.ImportBagArgs(bag=bag, out=out))
    assert not out.exists() and not list(tmp_path.glob("*.import-partial"))


def _restamped(store, message, stamp):
    msg = message[3]
    return (*message[:3], dataclasses.replace(msg, header=_header(store, stamp, msg.header.frame_id)))


def test_bad_bags_are_refused_naming_topic_and_time(log, store, tmp_path):
    good = log_messages(store, log, ticks=100)
    odometry = [k for k, m in enumerate(good) if m[0] == "/odometry"]
    joints = [k for k, m in enumerate(good) if m[0] == "/joint_states"]

    _refused(tmp_path / "missing", store, [m for m in good if m[0] != "/joint_targets"],
             r"has no topic /joint_targets \(joint_targets: sensor_msgs/msg/JointState\).*--schema.joint-targets")

    back = list(good)
    back[odometry[40]] = _restamped(store, good[odometry[40]], T0_NS + 38 * DT_NS)
    _refused(tmp_path / "back", store, back, r"/odometry at 0\.760 s .*message 40 comes 0\.020 s before")

    repeated = list(good)
    repeated[odometry[40]] = _restamped(store, good[odometry[40]], T0_NS + 39 * DT_NS)
    _refused(tmp_path / "repeat", store, repeated, r"/odometry at 0\.780 s .*message 40 repeats the stamp")

    gap = [m for k, m in enumerate(good) if k not in joints[50:60]]
    _refused(tmp_path / "gap", store, gap, r"/joint_states at 0\.980 s .*no message for 0\.220 s")

    nan = list(good)
    msg = good[odometry[30]][3]
    twist = dataclasses.replace(msg.twist.twist, linear=_vector(store, (np.nan, 0.0, 0.0)))
    nan[odometry[30]] = (*good[odometry[30]][:3], dataclasses.replace(
        msg, twist=dataclasses.replace(msg.twist, twist=twist)))
    _refused(tmp_path / "nan", store, nan, r"/odometry at 0\.600 s .*lin_vel_base holds NaN")

    renamed = [(m[0], m[1], m[2], dataclasses.replace(m[3], name=["LF_hip"] + list(m[3].name[1:])))
               if m[0] == "/joint_states" else m for m in good]
    _refused(tmp_path / "names", store, renamed, r"/joint_states at 0\.000 s .*joint 'LF_HAA' is missing")

    other_frame = [(m[0], m[1], m[2], grid_map_message(store, log["world"], T0_NS, frame="map"))
                   if m[0] == "/elevation_map" else m for m in good]
    _refused(tmp_path / "frame", store, other_frame, r"the map is in frame 'map', the odometry's pose in 'odom'")
