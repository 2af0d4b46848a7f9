"""Reality families: the model edits each physics family makes and what they do to a walking robot, and the
sensing families and safe-only windows of a "real" collection."""

import mujoco
import numpy as np
import pytest

from fdm_jax.data import collect as C
from fdm_jax.data import open_dataset
from fdm_jax.robots import get_platform
from fdm_jax.sim import reality as R
from fdm_jax.sim.rollout import Simulator
from fdm_jax.sim.scene import TERRAIN_GEOM, build_model
from fdm_jax.terrain import build_world


@pytest.fixture(scope="module")
def plane():
    return build_world("plane", 11)


def test_physics_families_edit_a_copy_and_nothing_else(plane):
    model = build_model(get_platform("quadruped_scripted").mjcf_path, plane)
    assert R.apply_physics(model, ("proprio_noise",)) is model
    edited = R.apply_physics(model, ("ice", "soft", "grass", "weak_motors"))
    terrain = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, TERRAIN_GEOM)
    assert np.all(edited.geom_friction[:, 0] == R.ICE_FRICTION) and np.all(model.geom_friction[:, 0] == 1.0)
    np.testing.assert_allclose(edited.geom_solref[terrain], R.SOFT_SOLREF)
    assert edited.opt.viscosity == R.GRASS_VISCOSITY and model.opt.viscosity == 0.0
    np.testing.assert_allclose(edited.actuator_gainprm[:, 0], 0.6 * model.actuator_gainprm[:, 0])
    np.testing.assert_allclose(edited.actuator_forcerange, 0.6 * model.actuator_forcerange)
    with pytest.raises(ValueError, match="unknown reality 'mud'"):
        R.apply_physics(model, ("mud",))
    with pytest.raises(ValueError, match="at most once"):
        R.check_realities(("ice", "ice"))


def _walk(world, reality, seconds=3.0):
    sim = Simulator("quadruped_scripted", world, backend="mujoco", reality=reality)
    qpos, qvel = sim.standing(np.array([[0.0, 0.0]]), np.zeros(1))
    return sim.run(qpos, qvel, lambda t: np.array([[0.8, 0.0, 0.0]], np.float32), int(seconds / 0.02))


def test_grass_slows_the_robot_and_weak_motors_lower_it(plane):
    nominal, grass, weak = (_walk(plane, r) for r in ((), ("grass",), ("weak_motors",)))
    travelled = {name: rec["pos_world"][0, -1, 0] - rec["pos_world"][0, 0, 0]
                 for name, rec in (("nominal", nominal), ("grass", grass))}
    assert travelled["grass"] < 0.9 * travelled["nominal"]
    assert np.mean(weak["pos_world"][0, 50:, 2]) < np.mean(nominal["pos_world"][0, 50:, 2]) - 0.01


def test_sensing_families_and_safe_only_windows(tmp_path):
    fields = dict(platform="quadruped_scripted", world="2d", envs=4, seconds=12.0, batch_envs=4, backend="mujoco", seed=5,
                  safe_only=True, progress=False)
    C.collect_main(C.CollectArgs(out=tmp_path / "sim", **fields))
    C.collect_main(C.CollectArgs(out=tmp_path / "real", reality=("proprio_noise", "map_bias"), **fields))
    sim, real = open_dataset(tmp_path / "sim"), open_dataset(tmp_path / "real")
    assert real.metadata["reality"] == ["proprio_noise", "map_bias"] and real.metadata["safe_only"]
    assert len(sim) == len(real) > 0 and not real.column("future_failure").any()
    np.testing.assert_array_equal(sim.column("future_pose"), real.column("future_pose"))
    noise = real.column("history_proprio") - sim.column("history_proprio")
    scale = R.proprio_noise_scale(noise.shape[-1])
    np.testing.assert_allclose(noise.reshape(-1, noise.shape[-1]).std(axis=0), scale, rtol=0.3, atol=1e-6)
    shift = real.column("height_scan") - sim.column("height_scan")
    inside = (np.abs(shift) > 0) | (sim.column("height_scan") < 1.0)
    assert np.median(shift[inside]) == pytest.approx(R.MAP_BIAS_M, abs=1e-4)
