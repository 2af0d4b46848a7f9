"""The predictability floor: exact twins stay identical, pushed twins drift apart, the unperturbed twin's
windows are the training windows `Simulator.run` gives for the same seed, the metrics score models on the
windows where neither twin fails, and a bad configuration is refused naming its field."""

import dataclasses

import numpy as np
import pytest

from fdm_jax.data import windows as W
from fdm_jax.eval import floor as F
from fdm_jax.eval.metrics import position_errors
from fdm_jax.models.const_vel import ConstantVelocityModel
from fdm_jax.sim.rollout import Simulator
from fdm_jax.terrain import build_world

SEED = 4
# Two starts: the twins of both share one batch, the windows come start-major, and on this world and seed
# an env has failed and respawned before the second start.
SMALL = F.FloorConfig(starts_s=(1.0, 5.0), push_mps=1e-2, envs=6)


@pytest.fixture(scope="module")
def sim_3d():
    return Simulator(SMALL.platform, build_world("3d", SEED), "mujoco")


@pytest.fixture(scope="module")
def pushed(sim_3d):
    return F.simulate_twin_windows(sim_3d, SMALL, SEED)


@pytest.fixture(scope="module")
def exact():
    return F.twin_windows(dataclasses.replace(SMALL, push_mps=0.0, starts_s=(1.0,)), "plane", SEED)


def test_unperturbed_twin_windows_are_the_windows_cut_from_simulator_run(sim_3d, pushed):
    inputs = F.rollout_inputs(sim_3d, SMALL, SEED)
    traj = sim_3d.run(inputs.qpos, inputs.qvel, lambda t: inputs.commands[t], SMALL.rollout_ticks,
                      respawn=inputs.pool)
    eligible = W.eligible_starts(traj["failed"], traj["valid"], W.episodes_of(traj), F.WINDOWS)
    t0 = np.array(SMALL.start_ticks)
    start, env = np.nonzero(eligible[:, t0].T)  # start-major, as the floor orders its windows
    expected = W.cut_windows(traj, env, t0[start], F.WINDOWS)
    expected.update(W.sense_windows(sim_3d.grid, traj["pos_world"][env, t0[start]], traj["yaw"][env, t0[start]]))
    assert len(env) > SMALL.envs and set(pushed.windows) == set(expected)
    assert traj["episode"][env, t0[start]].max() > 0  # a window of a respawned robot is among them
    for name, value in expected.items():
        np.testing.assert_array_equal(pushed.windows[name], value, err_msg=name)  # bit-identical
    # The run respawns an env after its failure; the window's labels freeze at it, and so does the twin.
    np.testing.assert_array_equal(pushed.failed, expected["future_failure"][:, -1])
    np.testing.assert_array_equal(pushed.env_id, env)


def test_pushed_twins_end_apart(pushed):
    neither = ~pushed.failed & ~pushed.twin_failed
    assert neither.sum() > 0 and np.all(np.isfinite(pushed.twin_distance))
    assert np.all(pushed.twin_distance[neither] > 0.0)
    assert pushed.twin_distance.max() < 10.0  # two robots walking 5 s under the same commands


def test_exact_twins_are_identical(exact):
    assert len(exact.failed) > 0
    assert np.all(exact.twin_distance == 0.0)
    np.testing.assert_array_equal(exact.failed, exact.twin_failed)
    metrics = F.floor_metrics(exact, {"const_vel": ConstantVelocityModel()})
    assert metrics["twin_distance_mean_m"] == 0.0 and metrics["failure_disagreement"] == 0.0
    const_vel = metrics["models"]["const_vel"]
    assert const_vel["final_error_mean_m"] > 0.0 and const_vel["ratio_to_floor"] is None


def test_metrics_score_models_on_the_windows_where_neither_twin_fails(pushed):
    metrics = F.floor_metrics(pushed, {"const_vel": ConstantVelocityModel()})
    assert set(metrics) == {"windows", "windows_neither_fails", "envs", "twin_distance_mean_m",
                            "twin_distance_mean_ci95", "twin_distance_median_m", "twin_distance_q90_m",
                            "failure_disagreement", "failure_disagreement_ci95", "models"}
    neither = ~pushed.failed & ~pushed.twin_failed
    assert metrics["windows"] == len(pushed.failed) and metrics["windows_neither_fails"] == neither.sum()
    assert metrics["envs"] == len(np.unique(pushed.env_id))
    lo, hi = metrics["twin_distance_mean_ci95"]
    assert lo <= metrics["twin_distance_mean_m"] <= hi
    assert metrics["twin_distance_median_m"] <= metrics["twin_distance_q90_m"]
    lo, hi = metrics["failure_disagreement_ci95"]
    assert 0.0 <= lo <= metrics["failure_disagreement"] <= hi <= 1.0
    const_vel = metrics["models"]["const_vel"]
    pose, _ = ConstantVelocityModel().predict(pushed.windows)
    final = position_errors(pose, pushed.windows["future_pose"])[neither, -1]
    assert const_vel["final_error_mean_m"] == pytest.approx(final.mean())
    assert const_vel["ratio_to_floor"] == pytest.approx(final.mean() / metrics["twin_distance_mean_m"])
    for key in ("final_error_mean", "ratio_to_floor"):
        lo, hi = const_vel[f"{key}_ci95"]
        assert lo <= const_vel[key if key == "ratio_to_floor" else f"{key}_m"] <= hi


@pytest.mark.parametrize("field, value", [
    ("starts_s", ()), ("starts_s", (1.1,)), ("starts_s", (0.0,)), ("starts_s", (2.0, 1.0)),
    ("push_mps", -1e-3), ("push_mps", float("nan")), ("envs", 0), ("envs", 2.5), ("platform", "biped"),
])
def test_a_bad_config_names_its_field(field, value):
    with pytest.raises(ValueError, match=f"FloorConfig.{field}"):
        F.FloorConfig(**{field: value})
