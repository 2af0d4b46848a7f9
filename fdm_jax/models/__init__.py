"""Forward dynamics models: `fdm` (ours), `kim` (baseline), `const_vel`, their inference families and runs.

Trained models are loaded with `fdm_jax.models.runs.load_model(RUN_DIR)`, without any training code.
May import: core, terrain, robots, sim, data (it needs only core today).
"""
