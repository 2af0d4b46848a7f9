"""Learned locomotion: the policy-training env in brax's interface, brax PPO training, trained policies.

`python -m fdm_jax train-policy` trains one (`fdm_jax.locomotion.train`); `fdm_jax.locomotion.policy.load_policy`
reads one without the training code.
May import: core, terrain, robots, sim, data.
"""

# brax imports mujoco.mjx on its own; importing it through our backends first drops mjx's notice about its
# optional warp backend, as every other command does.
import fdm_jax.sim.backends  # noqa: F401
