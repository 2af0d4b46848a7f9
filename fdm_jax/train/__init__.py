"""Training: losses, augmentation, the jitted train step and loop, checkpoints, model families, the CLI.

May import: core, terrain, robots, sim, data, models, plan (the rounds loop collects with the planner).
Never eval: train and eval sit side by side at the top; the command line and experiments/ sit above.
"""
