"""The oracle planner: the same MPPI with the simulator itself as its model, the upper bound of every
learned model on the navigation benchmark.

At each planning event every robot's candidates are rolled out by clones of that robot's true state (its
MuJoCo physics state and its env state: gait phase, last actions, failure state) with the real gait and
physics on the MuJoCo C backend, for the planner's whole horizon. What the oracle "predicts" is therefore
what would happen: the pose after each 0.5 s step and whether the clone has failed (base contact) or left
the world by then (failure probability 0 or 1). Its only errors are the ones MPPI itself makes: too few
candidates, a horizon too short, a reward that misleads.

That is more than any model of the robot can know: on rough ground the gait's outcome depends on
perturbations far below what a sensor resolves (`experiments/predictability.py`: twins 1e-4 rad and 1e-3
m/s apart end 0.3-0.5 m apart after 5 s in 3d). With ``perturbation_mps`` every clone's base is pushed by
a random horizontal velocity of that size (normal per axis), so each candidate's outcome is the one of a
robot indistinguishable from the true one. With one clone per candidate that is still one draw: among many
candidates the planner picks those whose draw went well. With ``clones`` > 1 every candidate is rolled out
by that many pushed clones, and its forecast is their mean pose and the share of them that failed by each
step: the failure probability a model at the predictability floor would give, and no more.

Cost: population x clones x horizon x 25 control ticks of every robot per planning event, so it is sized for a CPU
(`oracle_mppi_config`: 32 candidates, one iteration, replanning every 0.5 s) where the learned planners
use 512 candidates, two iterations and replan at 10 Hz.

The simulation runs on the host, inside the jitted planner, through `jax.pure_callback`: the planner code
(sampling, rewards, warm start) is the one every other model uses. `ClosedLoop(..., on_decide=oracle.set_truth)`
hands the oracle the robots' true states before each planning event.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from fdm_jax.geometry import pose_in_frame
from fdm_jax.plan import mppi
from fdm_jax.plan.model import PlanningModel
from fdm_jax.sim import env as env_lib
from fdm_jax.sim.backends import MujocoBackend
from fdm_jax.sim.rollout import COMMAND_HOLD_TICKS, Simulator

# Control ticks between the oracle's planning events: one command step (0.5 s, 2 Hz).
ORACLE_REPLAN_TICKS = COMMAND_HOLD_TICKS


def oracle_mppi_config(base: mppi.MPPIConfig) -> mppi.MPPIConfig:
    """The oracle's MPPI: `base` with 32 candidates and one iteration, what a 2-core CPU affords."""
    return dataclasses.replace(base, population=32, iterations=1)


class SimulatorOracle:
    """Forecasts command sequences by simulating them from the robots' true states (module docstring).

    sim: the Simulator of the episodes (MuJoCo C backend); its compiled tick halves step the clones.
    perturbation_mps: standard deviation (m/s, per horizontal axis) of the push given to every clone; 0: the
    clones are exact copies. seed: seeds the pushes. clones: pushed clones per candidate (module docstring).
    """

    def __init__(self, sim: Simulator, perturbation_mps: float = 0.0, seed: int = 0, clones: int = 1):
        if not isinstance(sim.backend, MujocoBackend):
            raise ValueError(f"the oracle planner simulates on the host: run it with --backend mujoco, "
                             f"not {sim.backend.name!r}")
        if not perturbation_mps >= 0.0:
            raise ValueError(f"the oracle's perturbation must be a speed >= 0 m/s, got {perturbation_mps}")
        if clones < 1 or (clones > 1 and not perturbation_mps):
            raise ValueError(f"the oracle's clones per candidate must be 1, or more with a perturbation > 0 "
                             f"(exact clones all do the same), got {clones} at {perturbation_mps} m/s")
        self.sim = sim
        self.perturbation_mps = perturbation_mps
        self.clones = clones
        self._rng = np.random.default_rng(seed)
        self._truth = None

    def set_truth(self, phys: np.ndarray, state: env_lib.EnvState) -> None:
        """The N robots' physics [N, nstate] and env state [N] the next planning event plans from."""
        self._truth = (np.asarray(phys), state)

    def simulate(self, commands: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """commands [N, K, T, 3] (robot i's K candidates) -> (pose [N, K, T, 4] (x, y, sin, cos) in robot i's
        frame at the event, failure [N, K, T]: the share of the candidate's clones that have failed or left
        the world by then; with one clone 0 or 1). With several clones the pose is their mean."""
        if self._truth is None:
            raise RuntimeError("SimulatorOracle.simulate before set_truth: run it in a ClosedLoop with "
                               "on_decide=oracle.set_truth")
        phys, state = self._truth
        n, k, horizon = commands.shape[:3]
        if n != len(phys):
            raise ValueError(f"the oracle was asked to plan for {n} robots but holds the state of {len(phys)}; "
                             "plan for all robots of the loop at once")
        m = self.clones
        clones_phys = np.repeat(phys, k * m, axis=0)
        if self.perturbation_mps:
            push = np.zeros((n * k * m, 3))
            push[:, :2] = self._rng.normal(0.0, self.perturbation_mps, (n * k * m, 2))
            clones_phys = self.sim.backend.pushed(clones_phys, push)
        clones = jax.tree.map(lambda x: jnp.repeat(x, k * m, axis=0), state)
        start_xy, start_yaw = clones.record.pos_world[:, :2], clones.record.yaw
        flat = np.repeat(np.asarray(commands, np.float32).reshape(n * k, horizon, 3), m, axis=0)
        poses, failed = [], []
        for step in range(horizon):
            for _ in range(COMMAND_HOLD_TICKS):
                clones_phys, clones = self.sim.host_tick(clones_phys, clones, flat[:, step])
            record = clones.record
            poses.append(np.asarray(pose_in_frame(record.pos_world[:, :2], record.yaw, start_xy, start_yaw)))
            failed.append(np.asarray(env_lib.frozen(record.failed, record.valid)))
        pose = np.stack(poses, axis=1).reshape(n, k, m, horizon, 4).mean(axis=2)
        failure = np.stack(failed, axis=1).reshape(n, k, m, horizon).mean(axis=2)
        return pose.astype(np.float32), failure.astype(np.float32)

    def planning_model(self) -> PlanningModel:
        """The oracle in the planning protocol (`fdm_jax.plan.model`): no observation, forecasts by simulation.

        Called for one robot under the loop's vmap over robots; the callback receives all robots' candidates
        at once ([N, K, T, 3]) and simulates them as one batch.
        """

        def simulate(commands):
            batched = commands.ndim == 4
            pose, failure = self.simulate(commands if batched else commands[None])
            return (pose, failure) if batched else (pose[0], failure[0])

        def forecast(params, encoding, commands):
            shapes = (jax.ShapeDtypeStruct(commands.shape[:-1] + (4,), jnp.float32),
                      jax.ShapeDtypeStruct(commands.shape[:-1], jnp.float32))
            return jax.pure_callback(simulate, shapes, commands, vmap_method="expand_dims")

        return PlanningModel(encode=lambda params, observation: (), forecast=forecast, name="oracle")
