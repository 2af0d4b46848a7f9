"""Forward dynamics models: `fdm` (ours), `kim` (baseline), `const_vel`, and the shared SE(2) `integrate`.

Trained models are loaded with `fdm_jax.train.checkpoint.load_model(RUN_DIR)`.
"""
