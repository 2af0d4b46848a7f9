"""Training: losses, augmentation, the jitted train step and loop, checkpoints, model families, the CLI.

May import: every layer below it (core, terrain, robots, sim, data, models, eval, plan: the rounds loop
collects with the planner). Only the command line (fdm_jax/__main__.py) and experiments/ sit above.
"""
