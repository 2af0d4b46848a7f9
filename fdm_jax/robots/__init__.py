"""Robots: our own MJCF files, platform specs and their controllers (trot gait, skid steer).

May import: core, terrain (the controllers read the height grid). Never the simulator that runs them.
"""

from fdm_jax.robots.platforms import PLATFORM_NAMES, Platform, get_platform

__all__ = ["PLATFORM_NAMES", "Platform", "get_platform"]
