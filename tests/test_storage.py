"""Storage round trips (world, trajectories, windows) and the window dataset reader."""

import json
import shutil

import numpy as np
import pytest

from fdm_jax.data import WindowDataset, open_dataset, storage
from fdm_jax.io import write_json_atomic
from fdm_jax.terrain.grid import World


def small_world():
    rng = np.random.default_rng(0)
    heights = rng.uniform(0, 0.3, (21, 31)).astype(np.float32)
    traversable = heights < 0.2
    return World.from_heights(heights, 0.1, origin=(-1.0, 2.0), name="tiny", seed=7, traversable=traversable)


def fake_windows(start, n, rng):
    return {
        "history_state": rng.normal(size=(n, 10, 5)).astype(np.float32),
        "height_scan": rng.normal(size=(n, 60, 46)).astype(np.float32),
        "future_failure": rng.uniform(size=(n, 10)) < 0.3,
        "t0": np.arange(start, start + n, dtype=np.int32),
    }


def finished_collection(path, batches=(300, 0, 250)):
    """A collection written batch by batch as collect does, plus its metadata; returns all windows."""
    root = storage.create_store(path, small_world())
    rng = np.random.default_rng(1)
    parts = []
    for n in batches:
        w = fake_windows(sum(len(p["t0"]) for p in parts), n, rng)
        storage.append_windows(root, w)
        parts.append(w)
    total = sum(batches)
    write_json_atomic(path / storage.METADATA_NAME,
                      {"platform": "quadruped", "windows": total, **storage.window_record(root)})
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def test_world_round_trip(tmp_path):
    world = small_world()
    root = storage.create_store(tmp_path, world)
    back = storage.read_world(storage.open_store(tmp_path))
    assert (back.name, back.seed, back.origin, back.resolution) == ("tiny", 7, (-1.0, 2.0), 0.1)
    np.testing.assert_array_equal(back.heights, world.heights)
    np.testing.assert_array_equal(back.traversable, world.traversable)
    assert back.grid().shape == (21, 31)
    assert "trajectories" in root and "windows" in root


def test_trajectory_batches_land_at_their_envs_in_any_order_and_rewrite_cleanly(tmp_path):
    root = storage.create_store(tmp_path, small_world())
    rng = np.random.default_rng(0)
    full = {"pos_world": rng.normal(size=(10, 7, 3)).astype(np.float32), "failed": rng.uniform(size=(10, 7)) < 0.5}
    for start in (8, 0, 4, 4):  # out of order, the last batch short, one batch written twice (a resume)
        storage.write_trajectories(root, {k: v[start:start + 4] for k, v in full.items()}, start, 10, 4)
    back = storage.open_store(tmp_path)["trajectories"]
    for name, values in full.items():
        np.testing.assert_array_equal(back[name][...], values)
        assert back[name].chunks[0] == 4


def test_windows_append_count_and_truncate(tmp_path):
    root = storage.create_store(tmp_path, small_world())
    assert storage.count_windows(root) == 0
    rng = np.random.default_rng(0)
    a, b = fake_windows(0, 5, rng), fake_windows(5, 3, rng)
    assert storage.append_windows(root, a) == 5
    assert storage.append_windows(root, b) == 8
    storage.truncate_windows(root, 5)
    assert storage.count_windows(root) == 5
    np.testing.assert_array_equal(storage.window_arrays(root)["height_scan"][...], a["height_scan"])
    # A batch cut off half-way leaves arrays of unequal length: detected, and undone by truncation.
    storage.window_arrays(root)["t0"].append(b["t0"])
    with pytest.raises(ValueError, match="differ in length"):
        storage.count_windows(root)
    storage.truncate_windows(root, 5)
    assert storage.count_windows(root) == 5


def test_write_json_atomic_replaces_and_leaves_no_temp(tmp_path):
    path = tmp_path / "progress.json"
    write_json_atomic(path, {"batches_done": 1})
    write_json_atomic(path, {"batches_done": 2})
    assert storage.read_json(path) == {"batches_done": 2}
    assert [p.name for p in tmp_path.iterdir()] == ["progress.json"]


@pytest.mark.parametrize("max_memory_bytes", [2**40, 0])  # in memory / read from the store per call
def test_dataset_random_access(tmp_path, max_memory_bytes):
    expected = finished_collection(tmp_path)
    ds = open_dataset(tmp_path, max_memory_bytes=max_memory_bytes)
    assert isinstance(ds, WindowDataset)
    assert len(ds) == 550 and ds.platform == "quadruped"
    assert ds.fields["height_scan"] == ((60, 46), "float32")
    idx = np.random.default_rng(3).integers(0, 550, 64)
    idx[:3] = [549, 0, 549]  # unsorted, repeated, both ends
    batch = ds[idx]
    for name, values in expected.items():
        np.testing.assert_array_equal(batch[name], values[idx])
        assert batch[name].dtype == values.dtype
    one = ds[7]
    assert one["history_state"].shape == (10, 5) and one["t0"] == 7
    assert ds.world().name == "tiny"
    with pytest.raises(IndexError, match="out of range"):
        ds[np.array([550])]
    with pytest.raises(TypeError, match="integers"):
        ds[np.array([0.5])]


def test_open_dataset_refuses_incomplete_and_empty_collections(tmp_path):
    with pytest.raises(FileNotFoundError, match="no collection"):
        open_dataset(tmp_path / "missing")
    finished_collection(tmp_path)
    (tmp_path / storage.METADATA_NAME).unlink()
    with pytest.raises(ValueError, match="incomplete collection.*--resume"):
        open_dataset(tmp_path)
    empty = tmp_path / "empty"
    storage.create_store(empty, small_world())
    write_json_atomic(empty / storage.METADATA_NAME, {"platform": "quadruped", "windows": 0, "fields": {}})
    with pytest.raises(ValueError, match="no windows"):
        open_dataset(empty)


def test_open_dataset_refuses_count_mismatch(tmp_path):
    finished_collection(tmp_path)
    meta = json.loads((tmp_path / storage.METADATA_NAME).read_text())
    write_json_atomic(tmp_path / storage.METADATA_NAME, {**meta, "windows": 551})
    with pytest.raises(ValueError, match="corrupt collection"):
        open_dataset(tmp_path)


def _chunks(path, name):
    return sorted(p for p in (path / storage.STORE_NAME / "windows" / name / "c").rglob("*") if p.is_file())


def test_a_missing_chunk_or_array_is_named_not_read_as_zeros(tmp_path):
    finished_collection(tmp_path / "a")
    _chunks(tmp_path / "a", "height_scan")[1].unlink()
    with pytest.raises(ValueError, match=r"windows/height_scan lacks 1 of its 3 chunk files"):
        open_dataset(tmp_path / "a")
    finished_collection(tmp_path / "b")
    shutil.rmtree(tmp_path / "b" / storage.STORE_NAME / "windows" / "t0")
    with pytest.raises(ValueError, match=r"window arrays \['t0'\] missing"):
        open_dataset(tmp_path / "b")


def test_a_damaged_chunk_is_found_by_verify_and_named(tmp_path):
    expected = finished_collection(tmp_path)
    open_dataset(tmp_path, verify=True)  # intact: passes
    chunk = _chunks(tmp_path, "history_state")[0]
    data = bytearray(chunk.read_bytes())
    data[len(data) // 2] ^= 0xFF
    chunk.write_bytes(bytes(data))
    with pytest.raises(ValueError, match=r"windows/history_state (cannot be read|differ)|values of .*history_state"):
        open_dataset(tmp_path, verify=True)
    assert expected["history_state"].shape == (550, 10, 5)


def test_a_corrupt_metadata_file_or_a_training_run_is_named(tmp_path):
    finished_collection(tmp_path)
    (tmp_path / storage.METADATA_NAME).write_text("{not json")
    with pytest.raises(ValueError, match="metadata.json is corrupt"):
        open_dataset(tmp_path)
    run = tmp_path / "run"
    run.mkdir()
    (run / "run.json").write_text("{}")
    with pytest.raises(ValueError, match="is a training run, not a collection"):
        open_dataset(run)
