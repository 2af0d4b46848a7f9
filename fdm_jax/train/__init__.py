"""Training: losses, augmentation, the jitted train step and loop, checkpoints, model families, the CLI."""
