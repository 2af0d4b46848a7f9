"""The collect command: argument checks, refusal of occupied directories, interruption and resume.

The end-to-end tests run the real simulator (MuJoCo backend) on the plane world at a tiny size.
"""

import dataclasses
import shutil

import numpy as np
import pytest

from fdm_jax.data import collect as C
from fdm_jax.data import open_dataset, storage
from fdm_jax.robots import PLATFORM_NAMES
from fdm_jax.sim.rollout import Simulator
from fdm_jax.terrain import WORLD_NAMES, build_world

PLATFORM = "quadruped"
WORLD = "plane"


def tiny_args(out, **overrides):
    fields = dict(platform=PLATFORM, world=WORLD, out=out, envs=4, seconds=8.0, batch_envs=2,
                  backend="mujoco", seed=3)
    return C.CollectArgs(**{**fields, **overrides})


@pytest.mark.parametrize("field, value, message", [
    ("platform", "hexapod", "unknown platform 'hexapod'; valid platforms: " + ", ".join(PLATFORM_NAMES)),
    ("world", "moon", "unknown world 'moon'; valid worlds: " + ", ".join(WORLD_NAMES)),
    ("backend", "gpu", "unknown backend 'gpu'"),
    ("envs", 0, "--envs must be positive and finite, got 0"),
    ("seconds", -1.0, "--seconds must be positive"),
    ("batch_envs", 0, "--batch-envs must be positive"),
    ("windows_per_env_s", -0.1, "--windows-per-env-s must be >= 0"),
    ("seconds", 5.0, "--seconds 5.0 is too short for one window: it needs at least 5.50 s"),
    ("planner_population", 3, "--planner-population must be at least 4"),
    ("parts", 3, "--parts 3 exceeds the collection's 2 batches"),
    ("part", 2, "--part 2 of --parts 1"),
    ("devices", 2, "--devices 2 splits envs over devices with MJX: add --backend mjx"),
    ("resume", True, None),  # with overwrite below
])
def test_bad_arguments_are_refused_before_any_work(tmp_path, field, value, message):
    out = tmp_path / "run"
    extra = {"overwrite": True} if field == "resume" else {}
    with pytest.raises(ValueError) as err:
        C.collect_main(tiny_args(out, **{field: value}, **extra))
    if message:
        assert message in str(err.value)
    else:
        assert "--overwrite and --resume" in str(err.value)
    assert not out.exists()


def test_preset_fills_sizes_and_batch_is_capped_by_envs(tmp_path):
    args = C.resolve_args(C.CollectArgs(platform=PLATFORM, world=WORLD, out=tmp_path, backend="mujoco"))
    demo = C.PRESETS["demo"]
    assert (args.envs, args.seconds, args.batch_envs) == (demo.envs, demo.seconds, demo.batch_envs)
    assert C.resolve_args(tiny_args(tmp_path, envs=3, batch_envs=64)).batch_envs == 3
    assert C.resolve_args(tiny_args(tmp_path, backend="auto")).backend in ("mjx", "mujoco")


def test_occupied_directories(tmp_path):
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    with pytest.raises(FileExistsError, match="--overwrite"):
        C.collect_main(tiny_args(foreign))
    with pytest.raises(FileExistsError, match="not a fdm_jax collection"):
        C.collect_main(tiny_args(foreign, overwrite=True))
    with pytest.raises(ValueError, match="holds no collection progress"):
        C.collect_main(tiny_args(foreign, resume=True))
    assert (foreign / "notes.txt").read_text() == "keep me"


class Interrupt(Exception):
    """Stands for Ctrl-C or a killed job in the middle of a collection."""


@pytest.fixture(scope="module")
def simulate():
    """The real rollout, compiled once for the whole module; counts its calls."""
    real = C.random_rollout(Simulator(PLATFORM, build_world(WORLD, 3), "mujoco"))

    def counted(*args, **kwargs):
        counted.calls += 1
        if counted.calls == counted.interrupt_at:
            raise Interrupt
        return real(*args, **kwargs)

    counted.calls, counted.interrupt_at = 0, None
    return counted


def run(args, simulate, interrupt_at=None):
    simulate.calls, simulate.interrupt_at = 0, interrupt_at
    return C.collect_main(args, rollout_for=lambda args, world: simulate)


@pytest.fixture(scope="module")
def complete(tmp_path_factory, simulate):
    out = tmp_path_factory.mktemp("collect") / "complete"
    return out, run(tiny_args(out), simulate)


def test_complete_collection(complete):
    out, metadata = complete
    assert (metadata["platform"], metadata["world"], metadata["backend"], metadata["seed"]) == (
        PLATFORM, WORLD, "mujoco", 3)
    assert (metadata["envs"], metadata["seconds"], metadata["records_per_env"]) == (4, 8.0, 401)
    assert metadata["dt"] == 0.02 and metadata["history_stride"] == 2
    assert set(metadata["versions"]) == set(C.VERSIONED_PACKAGES)
    assert storage.read_json(out / storage.METADATA_NAME) == metadata
    ds = open_dataset(out)
    n = len(ds)
    assert n == metadata["windows"] > 0
    batch = ds[np.arange(n)]
    p = metadata["proprio_dim"]
    shapes = {"history_state": (10, 5), "history_proprio": (10, p), "history_base_vel": (10, 6),
              "height_scan": (60, 46), "lidar": (360,), "commands": (10, 3), "future_pose": (10, 4),
              "future_failure": (10,), "env_id": (), "t0": (), "pose_world_t0": (3,)}
    assert {k: v.shape[1:] for k, v in batch.items()} == shapes
    assert batch["future_failure"].dtype == bool
    assert set(np.unique(batch["env_id"])) <= {0, 1, 2, 3} and (batch["t0"] % 25 == 0).all()
    # Windows agree with the stored trajectories they were cut from.
    traj = storage.open_store(out)["trajectories"]
    env, t0 = batch["env_id"], batch["t0"]
    np.testing.assert_allclose(batch["pose_world_t0"][:, :2], traj["pos_world"][...][env, t0, :2])
    np.testing.assert_allclose(batch["history_proprio"][:, -1], traj["proprio"][...][env, t0])
    np.testing.assert_allclose(np.linalg.norm(batch["future_pose"][..., 2:], axis=-1), 1.0, atol=1e-5)
    np.testing.assert_allclose(batch["history_state"][:, -1, :4], np.broadcast_to([0, 0, 0, 1], (n, 4)), atol=1e-5)
    np.testing.assert_array_equal(ds.world().heights, build_world(WORLD, 3).heights)


def test_window_commands_are_the_ones_held_during_each_step(complete):
    """The simulator's record t holds the command in force during [t dt, (t+1) dt), so over
    prediction step k the records hold exactly the window's commands[k]."""
    out, _ = complete
    ds = open_dataset(out)
    batch = ds[np.arange(len(ds))]
    command = storage.open_store(out)["trajectories"]["command"][...]
    for k in range(10):
        ticks = batch["t0"][:, None] + 25 * k + np.arange(25)
        held = command[batch["env_id"][:, None], ticks]
        np.testing.assert_array_equal(held, np.broadcast_to(batch["commands"][:, k, None], held.shape))


def test_interrupted_run_is_incomplete_and_resume_reproduces_it(tmp_path, complete, simulate):
    out = tmp_path / "interrupted"
    with pytest.raises(Interrupt):
        run(tiny_args(out), simulate, interrupt_at=2)
    assert not (out / storage.METADATA_NAME).exists()
    assert storage.read_json(out / storage.PROGRESS_NAME)["batches_done"] == 1
    with pytest.raises(ValueError, match="incomplete collection.*--resume"):
        open_dataset(out)
    with pytest.raises(FileExistsError, match="--resume"):
        run(tiny_args(out), simulate)
    with pytest.raises(ValueError, match="arguments differ.*seed: stored 3, given 4"):
        run(tiny_args(out, seed=4, resume=True), simulate)

    # As if the job died after writing the second batch's windows but before recording the batch.
    root = storage.open_store(out, mode="r+")
    for _, array in storage.window_arrays(root).items():
        array.resize((array.shape[0] + 5,) + array.shape[1:])

    resumed = run(tiny_args(out, resume=True), simulate)
    assert simulate.calls == 1  # only the unfinished batch ran again
    reference_dir, reference = complete
    assert resumed == reference
    ref, again = open_dataset(reference_dir), open_dataset(out)
    idx = np.arange(len(ref))
    for name, values in ref[idx].items():
        np.testing.assert_array_equal(again[idx][name], values)
    assert run(tiny_args(out, resume=True), simulate) == reference  # complete: nothing to do


def test_parts_read_back_as_the_unsplit_collection(tmp_path, complete, simulate):
    """Two runs each collect half the batches; the parts read as the one collection, window for window."""
    out = tmp_path / "split"
    for part in (0, 1):
        run(tiny_args(out, part=part, parts=2), simulate)
        assert simulate.calls == 1
    reference_dir, reference = complete
    whole, parts = open_dataset(reference_dir), open_dataset(out)
    assert len(parts) == len(whole)
    assert {k: parts.metadata[k] for k in ("windows", "episodes", "envs")} == {
        k: reference[k] for k in ("windows", "episodes", "envs")}
    idx = np.arange(len(whole))
    for name, values in whole[idx].items():
        np.testing.assert_array_equal(parts[idx][name], values, err_msg=name)
    np.testing.assert_array_equal(parts.column("env_id"), whole.column("env_id"))


def test_a_missing_or_foreign_part_is_refused(tmp_path, simulate):
    out = tmp_path / "split"
    run(tiny_args(out, part=0, parts=2), simulate)
    with pytest.raises(ValueError, match="part_1 is missing or unfinished"):
        open_dataset(out)
    run(tiny_args(out, part=1, parts=2, seed=4), simulate)
    with pytest.raises(ValueError, match="is not a part of the collection.*seed 3 vs 4"):
        open_dataset(out)


def test_recut_at_the_collections_density_gives_its_windows_back(tmp_path, complete):
    from fdm_jax.data.recut import RecutArgs, recut_main

    source, reference = complete
    again = recut_main(RecutArgs(data=source, out=tmp_path / "same", windows_per_env_s=reference["windows_per_env_s"]))
    assert again["windows"] == reference["windows"] and again["integrity"] == reference["integrity"]
    assert not (tmp_path / "same.recut-partial").exists()
    denser = recut_main(RecutArgs(data=source, out=tmp_path / "denser", windows_per_env_s=2.0))
    assert denser["windows"] > 2 * reference["windows"]
    assert (denser["seed"], denser["selection_seed"], denser["recut_from"]) == (3, 3, str(source.resolve()))
    ds = open_dataset(tmp_path / "denser")
    batch = ds[np.arange(len(ds))]
    traj = storage.open_store(source)["trajectories"]
    np.testing.assert_allclose(batch["history_proprio"][:, -1], traj["proprio"][...][batch["env_id"], batch["t0"]])
    with pytest.raises(ValueError, match="no trajectories .*recut from the original collection"):
        recut_main(RecutArgs(data=tmp_path / "denser", out=tmp_path / "again"))
    with pytest.raises(FileExistsError, match="--overwrite"):
        recut_main(RecutArgs(data=source, out=tmp_path / "denser"))
    with pytest.raises(ValueError, match="lies in --data"):
        recut_main(RecutArgs(data=source, out=source / "inside"))


def test_overwrite_clears_an_old_collection_first(tmp_path, complete):
    out = tmp_path / "old"
    shutil.copytree(complete[0], out)

    def simulate_nothing(*args, **kwargs):
        raise Interrupt

    with pytest.raises(Interrupt):
        C.collect_main(dataclasses.replace(tiny_args(out), overwrite=True),
                       rollout_for=lambda args, world: simulate_nothing)
    assert not (out / storage.METADATA_NAME).exists()
    assert storage.read_json(out / storage.PROGRESS_NAME)["batches_done"] == 0


def test_a_bad_planner_run_fails_before_overwrite_deletes_anything(tmp_path, complete):
    from fdm_jax.plan.driven import collection_rollout

    out = tmp_path / "old"
    shutil.copytree(complete[0], out)
    args = dataclasses.replace(tiny_args(out), overwrite=True, planner_share=0.5, planner_run=tmp_path / "no_run")
    with pytest.raises(ValueError, match="not a training run"):
        C.collect_main(args, rollout_for=collection_rollout)
    assert (out / storage.METADATA_NAME).exists()  # the old collection is untouched
    with pytest.raises(ValueError, match="not a training run"):
        C.collect_main(dataclasses.replace(args, out=tmp_path / "new"), rollout_for=collection_rollout)
    assert not (tmp_path / "new").exists()  # and no half-made output for the corrected command to refuse
