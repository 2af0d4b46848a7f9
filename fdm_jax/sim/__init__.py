"""Simulation: the MuJoCo scene of a world, the env tick (controller, physics, sensors, failure labels) on
the MJX or MuJoCo C backend, and batched closed-loop rollouts driven by a command function.

May import: core, terrain, robots. What drives the envs (random commands, a planner) comes from above.
"""
