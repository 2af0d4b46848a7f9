"""`python -m fdm_jax view`: the terrain mesh keeps obstacles, and recordings of a collection and of
navigation episodes read back with rerun's own reader, with the entities the docstring promises."""

import dataclasses
import json

import mujoco
import numpy as np
import pytest
from rerun.chunk import RrdReader

from fdm_jax.data import storage
from fdm_jax.eval import view as V
from fdm_jax.plan.episodes import BenchmarkConfig
from fdm_jax.terrain.grid import World


def rows_by_entity(path) -> dict[str, int]:
    rows = {}
    for chunk in RrdReader(path).stream():
        rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    return rows


def test_terrain_mesh_pools_down_and_keeps_a_thin_wall():
    heights = np.zeros((41, 61), np.float32)
    heights[:, 30] = 1.5  # one cell thick: a stride-3 subsample would drop it, max-pooling must not
    world = World.from_heights(heights, 0.1, origin=(2.0, -1.0))
    vertices, triangles, colors = V.terrain_mesh(world, max_vertices=300)
    assert len(vertices) <= 300 and colors.shape == (len(vertices), 3) and colors.dtype == np.uint8
    assert vertices[:, 2].max() == pytest.approx(1.5)
    assert triangles.min() == 0 and triangles.max() == len(vertices) - 1
    assert vertices[:, 0].min() == pytest.approx(2.0) and vertices[:, 0].max() == pytest.approx(8.0)
    assert vertices[:, 1].min() == pytest.approx(-1.0) and vertices[:, 1].max() == pytest.approx(3.0)
    full, _, _ = V.terrain_mesh(world, max_vertices=10**6)
    assert len(full) == heights.size, "no pooling when the grid fits"


def _tiny_collection(out):
    """A store with a flat 4 x 3 m world and 3 env slots x 11 records: env 1 fails at record 5 and starts a
    second episode, env 2 is frozen (invalid) after record 7."""
    world = World.from_heights(np.zeros((31, 41), np.float32), 0.1)
    root = storage.create_store(out, world)
    t = np.arange(11)
    pos = np.zeros((3, 11, 3), np.float32)
    pos[..., 0] = 0.5 + 0.1 * t
    pos[..., 1] = np.array([0.5, 1.5, 2.5])[:, None]
    episode = np.zeros((3, 11), np.int32)
    episode[1, 6:] = 1
    failed = np.zeros((3, 11), bool)
    failed[1, 5] = True
    valid = np.ones((3, 11), bool)
    valid[2, 8:] = False
    storage.write_trajectories(root, {"pos_world": pos, "episode": episode, "failed": failed, "valid": valid},
                               0, 3, 3)
    (out / storage.METADATA_NAME).write_text(json.dumps({"platform": "quadruped", "dt": 0.02}))
    return world


def test_collection_recording_and_world_xml(tmp_path):
    world = _tiny_collection(tmp_path / "data")
    out = V.view_main(V.ViewArgs(out=tmp_path / "c.rrd", data=tmp_path / "data", save_xml=tmp_path / "w.xml"))
    rows = rows_by_entity(out)
    assert rows["/world/terrain"] == 1
    assert {f"/collection/env_{e}/paths" for e in range(3)} <= set(rows)
    assert "/collection/env_1/failures" in rows and "/collection/env_0/failures" not in rows
    assert rows["/collection/bases"] >= 11, "the bases move over every record"
    assert not (tmp_path / "c.rrd.partial").exists()
    model = mujoco.MjModel.from_xml_path(str(tmp_path / "w.xml"))
    assert model.nhfield == 1 and (model.hfield_nrow[0], model.hfield_ncol[0]) == world.heights.shape


def test_navigation_recording_has_candidates_at_planning_events(tmp_path):
    short = dataclasses.replace(BenchmarkConfig(), timeout_s=1.0)
    out = V.view_main(V.ViewArgs(out=tmp_path / "n.rrd", world="nav2d", planner="heuristic", episodes=1), short)
    rows = rows_by_entity(out)
    assert {"/world/terrain", "/navigation/episode_0/path", "/navigation/episode_0/goal",
            "/navigation/episode_0/base"} <= set(rows)
    assert rows["/navigation/episode_0/candidates"] == 3 == rows["/navigation/episode_0/chosen"]


@pytest.mark.parametrize("overrides, message", [
    ({}, "either --data"),
    ({"world": "nav2d", "data": "d"}, "either --data"),
    ({"world": "moon"}, "unknown --world"),
    ({"world": "2d", "planner": "heuristic"}, "planning world"),
    ({"world": "nav2d", "planner": "astar"}, "unknown --planner"),
    ({"world": "nav2d", "episodes": 0}, "--episodes"),
    ({"world": "nav2d", "out": "x.png"}, "a .rrd file"),
])
def test_bad_arguments_are_refused(tmp_path, overrides, message):
    overrides = {"out": tmp_path / "v.rrd", **overrides}
    args = V.ViewArgs(**{k: (tmp_path / v if k in ("data", "out") else v) for k, v in overrides.items()})
    with pytest.raises(ValueError, match=message):
        V.view_main(args)
