"""The paper's simulation results (docs/reference.md, "The paper's results"), shown beside ours in reports.

Keys follow our method, world and planner names.
"""

# Final-step (5 s) position error, mean and std, m, per paper table (ANYmal in simulation). The two tables
# come from separate runs: "fdm" differs slightly between them.
FINAL_ERROR_M = {
    "methods_env": {
        "plane": {"const_vel": (0.32, 0.24), "kim": (0.45, 0.33), "fdm": (0.13, 0.19)},
        "2d": {"const_vel": (1.33, 1.17), "kim": (0.37, 0.41), "fdm": (0.28, 0.34)},
        "2d3d": {"const_vel": (1.08, 1.11), "kim": (0.45, 0.45), "fdm": (0.30, 0.37)},
        "3d": {"const_vel": (0.99, 1.06), "kim": (0.44, 0.45), "fdm": (0.28, 0.35)},
    },
    "model_ablations": {
        "plane": {"fdm": (0.14, 0.16), "no_state": (0.14, 0.17), "no_proprio": (1.22, 0.81),
                  "no_height_scan": (0.44, 0.40)},
        "2d": {"fdm": (0.23, 0.28), "no_state": (0.22, 0.27), "no_proprio": (0.25, 0.32),
               "no_height_scan": (0.48, 0.51)},
        "2d3d": {"fdm": (0.26, 0.32), "no_state": (0.26, 0.32), "no_proprio": (0.32, 0.35),
                 "no_height_scan": (0.43, 0.43)},
        "3d": {"fdm": (0.27, 0.32), "no_state": (0.27, 0.32), "no_proprio": (0.28, 0.32),
               "no_height_scan": (0.41, 0.41)},
    },
}

# Failure F1 (methods_env scores the FDM only; on the plane, with too few failures, the paper greys it).
F1 = {
    "methods_env": {"2d": {"fdm": 0.90}, "2d3d": {"fdm": 0.85}, "3d": {"fdm": 0.85}},
    "model_ablations": {
        "2d": {"fdm": 0.92, "no_state": 0.89, "no_proprio": 0.88, "no_height_scan": 0.78},
        "2d3d": {"fdm": 0.93, "no_state": 0.87, "no_proprio": 0.86, "no_height_scan": 0.79},
        "3d": {"fdm": 0.88, "no_state": 0.87, "no_proprio": 0.86, "no_height_scan": 0.80},
    },
}

# Planning success rate, % (paper: 2D / 3D planning worlds).
SUCCESS_PERCENT = {
    "nav2d": {"fdm": 88.3, "kim": 78.3, "heuristic": 82.5, "fdm_no_risk": 85.9},
    "nav3d": {"fdm": 73.8, "kim": 48.8, "heuristic": 33.1, "fdm_no_risk": 69.2},
}


def final_error(world: str, method: str, table: str = "methods_env") -> str:
    """'mean ± std' of the paper's table, or '-' where it reports none."""
    value = FINAL_ERROR_M[table].get(world, {}).get(method)
    return "-" if value is None else f"{value[0]:.2f} ± {value[1]:.2f}"


def f1(world: str, method: str, table: str = "methods_env") -> str:
    value = F1[table].get(world, {}).get(method)
    return "-" if value is None else f"{value:.2f}"


def success(world: str, planner: str) -> str:
    value = SUCCESS_PERCENT.get(world, {}).get(planner)
    return "-" if value is None else f"{value:.1f}"


# Real-world fine-tuning (paper's fine-tuning experiment): the drop of the mean position error on held-out
# logs of each environment after mixing real data into training at a small constant learning rate.
FINE_TUNE_ERROR_REDUCTION = {"forest": 0.3438, "snow": 0.3055, "pavement": 0.3030}
