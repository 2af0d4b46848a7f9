"""`bench collect`'s figures from its measurements: interleaved pairs give a median ratio with its spread."""

import pytest

from fdm_jax.data.bench import Rate, ratio_summary


def test_ratio_summary_is_the_median_of_the_pairs_with_their_range():
    ceilings = [Rate(100.0, 1.0, 2.0), Rate(100.0, 2.0, 2.0), Rate(100.0, 1.0, 2.0)]
    loops = [Rate(80.0, 1.0, 2.0), Rate(60.0, 2.0, 4.0), Rate(70.0, 1.0, 2.0)]
    summary = ratio_summary(ceilings, loops)
    # A pair measured while the machine was slow (the second) keeps its ratio: that is why pairs interleave.
    assert summary["closed_loop_ratio"] == pytest.approx(0.7)
    assert summary["closed_loop_ratio_range"] == pytest.approx([0.6, 0.8])
    assert summary["closed_loop_cpu_ratio"] == pytest.approx(0.7)
    assert summary["ceiling_steps_per_s"] == pytest.approx(100.0)
    assert summary["steps_per_s"] == pytest.approx(70.0)
    assert summary["repeats"] == 3


def test_the_ceiling_replays_the_physics_the_closed_loop_ran():
    """The ceiling's controls are the closed loop's own: stepping the engine through them alone retraces the
    closed loop's walk, so the ratio compares the same physics with and without everything around it."""
    import numpy as np

    from fdm_jax.data.bench import WALK_COMMAND, walk_controls
    from fdm_jax.sim.rollout import Simulator
    from fdm_jax.terrain import build_world

    sim = Simulator("quadruped_scripted", build_world("plane", 0), "mujoco")
    qpos, qvel = sim.spawn(0, 4)
    n_ticks = 50
    controls = walk_controls(sim, qpos, qvel, n_ticks)
    records = sim.run(qpos, qvel, lambda t: np.tile(np.array([WALK_COMMAND], np.float32), (4, 1)), n_ticks)
    assert not (records["failed"] | ~records["valid"]).any(), "the replay is only the walk while nobody froze"
    state = sim.backend.init(qpos, qvel)
    for t in range(n_ticks):
        state = sim.backend.advance(state, controls[:, t])
    replayed, _ = sim.backend.qpos_qvel(state)
    np.testing.assert_array_equal(replayed[:, :3].astype(np.float32), records["pos_world"][:, -1])
    assert np.linalg.norm(records["pos_world"][:, -1, :2] - records["pos_world"][:, 0, :2], axis=1).min() > 0.1
    sim.backend.close()


def test_the_engine_by_tick_ratio_is_the_median_of_its_rounds():
    ceilings = [Rate(100.0, 1.0, 2.0), Rate(100.0, 2.0, 2.0), Rate(100.0, 1.0, 2.0)]
    loops = [Rate(70.0, 1.0, 2.0)] * 3
    by_tick = [Rate(90.0, 1.0, 2.0), Rate(50.0, 1.0, 2.0), Rate(95.0, 1.0, 2.0)]
    summary = ratio_summary(ceilings, loops, by_tick)
    assert summary["engine_by_tick_ratio"] == pytest.approx(0.95)  # ratios 0.9, 1.0, 0.95
    assert "engine_by_tick_ratio" not in ratio_summary(ceilings, loops)
