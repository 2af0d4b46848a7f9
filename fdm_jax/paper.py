"""The paper's simulation results (docs/reference.md, "The paper's results"), shown beside ours in reports.

Keys follow our method, world and planner names.
"""

# Final-step (5 s) position error, mean and std, m (paper table methods_env; ANYmal in simulation).
FINAL_ERROR_M = {
    "plane": {"const_vel": (0.32, 0.24), "kim": (0.45, 0.33), "fdm": (0.13, 0.19)},
    "2d": {"const_vel": (1.33, 1.17), "kim": (0.37, 0.41), "fdm": (0.28, 0.34)},
    "2d3d": {"const_vel": (1.08, 1.11), "kim": (0.45, 0.45), "fdm": (0.30, 0.37)},
    "3d": {"const_vel": (0.99, 1.06), "kim": (0.44, 0.45), "fdm": (0.28, 0.35)},
}

# Failure F1 of the FDM (the plane has too few failures to score).
FDM_F1 = {"2d": 0.90, "2d3d": 0.85, "3d": 0.85}

# Planning success rate, % (paper: 2D / 3D planning worlds).
SUCCESS_PERCENT = {
    "nav2d": {"fdm": 88.3, "kim": 78.3, "heuristic": 82.5, "fdm_no_risk": 85.9},
    "nav3d": {"fdm": 73.8, "kim": 48.8, "heuristic": 33.1, "fdm_no_risk": 69.2},
}


def final_error(world: str, method: str) -> str:
    """'mean ± std' of the paper, or '-' where it reports none."""
    value = FINAL_ERROR_M.get(world, {}).get(method)
    return "-" if value is None else f"{value[0]:.2f} ± {value[1]:.2f}"


def f1(world: str, method: str) -> str:
    value = FDM_F1.get(world) if method == "fdm" else None
    return "-" if value is None else f"{value:.2f}"


def success(world: str, planner: str) -> str:
    value = SUCCESS_PERCENT.get(world, {}).get(planner)
    return "-" if value is None else f"{value:.1f}"
