"""The planner's reward (paper, Path Planning): a terminal goal term and a risk term, as costs to minimise.

reward = -(pose_cost + risk_cost + neighbour_cost), per candidate command sequence:
- pose_cost = lambda_pose * ||p_T - g||, times lambda_pull when closer than delta_pose (a pull towards the
  goal once it is within reach), plus optionally lambda_path * mean_t ||p_t - g|| (not in the paper);
- risk_cost = lambda_risk if the predicted failure probability of any step exceeds delta_risk (plus,
  optionally, a grade times that highest probability, so that risky candidates are ranked by how risky
  they are; not in the paper);
- neighbour_cost = sum over the q candidates whose predicted paths (all steps' xy, flattened) lie nearest
  of their risk_cost divided by their distance: a candidate beside risky ones is distrusted too, which
  guards against an isolated false negative of the model's failure prediction.
"""

import dataclasses

import jax
import jax.numpy as jnp

from fdm_jax.exported import Rewards


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    """Weights and thresholds of the reward (docs/reference.md, Planner (MPPI): the authors' code values).

    pose_weight: lambda_pose, cost per metre of terminal distance to the goal.
    pull_distance: delta_pose, m; pull_factor: lambda_pull, the pose cost's multiplier inside it.
    risk_weight: lambda_risk, the cost of a candidate with any step's failure probability > risk_threshold.
    neighbours: q, how many nearest other candidates add their risk cost (the paper: 3 for the FDM, 4 for
      the heuristic baseline).
    neighbour_distance_floor: m; neighbour distances are clipped below at this, so near-duplicates of a
      risky path cost a bounded amount instead of dividing by zero.
    path_weight: cost per metre of the mean distance to the goal over all steps, beside the terminal term
      (0, the paper's: terminal only). It prefers candidates that get close early, against plans that
      stall while their terminal point already lies within reach.
    risk_steps: only the first risk_steps prediction steps count towards the risk term (None, the
      paper's: all). The model forecasts open-loop command sequences while the planner replans long
      before a late step, so a late forecast failure might be one it can still steer away from; at medium
      scale it is not (4 or 6 steps cost 25-44 points of nav2d success, experiments/results/medium).
    risk_grade: cost per unit of a risky candidate's highest step failure probability, beside risk_weight
      (0, the paper's: every risky candidate costs the same). A safe candidate still beats every risky one;
      among risky ones a grade ranks the less risky first, where the flat cost ranks by the goal term alone
      and so prefers the candidate that heads on into what the model has just called dangerous.
    """

    pose_weight: float = 10.0
    pull_distance: float = 0.3
    pull_factor: float = 0.1
    risk_weight: float = 1000.0
    risk_threshold: float = 0.5
    neighbours: int = 3
    neighbour_distance_floor: float = 0.1
    path_weight: float = 0.0
    risk_steps: int | None = None
    risk_grade: float = 0.0

    def __post_init__(self):
        for name in ("pose_weight", "pull_distance", "pull_factor", "risk_weight", "neighbour_distance_floor",
                     "path_weight", "risk_grade"):
            if getattr(self, name) < 0:
                raise ValueError(f"RewardConfig.{name} = {getattr(self, name)}: must not be negative")
        if not 0.0 <= self.risk_threshold < 1.0:
            raise ValueError(f"RewardConfig.risk_threshold = {self.risk_threshold}: a probability in [0, 1)")
        if self.neighbours < 0:
            raise ValueError(f"RewardConfig.neighbours = {self.neighbours}: must be 0 (off) or more")
        if self.risk_steps is not None and self.risk_steps < 1:
            raise ValueError(f"RewardConfig.risk_steps = {self.risk_steps}: at least 1 step, or None for all")


def pose_cost(terminal_xy: jnp.ndarray, goal_xy: jnp.ndarray, cfg: RewardConfig) -> jnp.ndarray:
    """terminal_xy [K, 2], goal_xy [2], both m in the robot frame at t0 -> cost [K]."""
    distance = jnp.linalg.norm(terminal_xy - goal_xy, axis=-1)
    pull = jnp.where(distance < cfg.pull_distance, cfg.pull_factor, 1.0)
    return cfg.pose_weight * pull * distance


def highest_risk(failure_prob: jnp.ndarray, cfg: RewardConfig) -> jnp.ndarray:
    """failure_prob [K, T] -> [K]: the highest probability over the steps the risk term counts (the first
    risk_steps, all by default)."""
    return jnp.max(failure_prob[..., :cfg.risk_steps], axis=-1)


def risk_cost(failure_prob: jnp.ndarray, cfg: RewardConfig) -> jnp.ndarray:
    """failure_prob [K, T] -> cost [K]: where `highest_risk` exceeds the threshold, risk_weight + risk_grade
    * highest_risk; else 0."""
    highest = highest_risk(failure_prob, cfg)
    return jnp.where(highest > cfg.risk_threshold, cfg.risk_weight + cfg.risk_grade * highest, 0.0)


NEAREST_BLOCK = 32  # columns per block of the two-stage nearest-neighbour search


def smallest_per_row(values: jnp.ndarray, q: int) -> tuple[jnp.ndarray, jnp.ndarray]:
    """The q smallest entries of every row: (-value [K, q] largest first, as `lax.top_k` of -values, and
    column [K, q]).

    Exact, in two stages: the q smallest lie in the q blocks of columns with the smallest block minima, so
    top_k runs over the block minima and then over those q blocks only. XLA:CPU's top_k over a whole
    [2048, 2048] row set measured 2-3x slower than a block-min reduction plus these two small top_ks.
    """
    rows, cols = values.shape
    if cols % NEAREST_BLOCK or cols // NEAREST_BLOCK < q:
        return jax.lax.top_k(-values, q)
    blocks = values.reshape(rows, cols // NEAREST_BLOCK, NEAREST_BLOCK)
    _, best_blocks = jax.lax.top_k(-jnp.min(blocks, axis=-1), q)
    # Ascending block order keeps top_k's preference for the lower column among equal values.
    best_blocks = jnp.sort(best_blocks, axis=-1)
    candidates = jnp.take_along_axis(blocks, best_blocks[:, :, None], axis=1).reshape(rows, q * NEAREST_BLOCK)
    neg_values, position = jax.lax.top_k(-candidates, q)
    column = jnp.take_along_axis(best_blocks, position // NEAREST_BLOCK, axis=1) * NEAREST_BLOCK
    return neg_values, column + position % NEAREST_BLOCK


def neighbour_cost(path_xy: jnp.ndarray, own_risk_cost: jnp.ndarray, cfg: RewardConfig) -> jnp.ndarray:
    """Risk cost of each candidate's q nearest other candidates, each over its distance.

    Args:
      path_xy: [K, T, 2] predicted positions, m; paths are compared as flattened [2T] vectors.
      own_risk_cost: [K] from `risk_cost`.

    Returns:
      [K] sum over the q nearest j != i of own_risk_cost[j] / max(||path_i - path_j||, floor).
    """
    if cfg.neighbours == 0:
        return jnp.zeros_like(own_risk_cost)
    flat = path_xy.reshape(path_xy.shape[0], -1)
    # |a - b|^2 through one matmul: K^2 x 2T work instead of K^2 x 2T memory. At full precision: a GPU's
    # default TF32 matmul would move distances by centimetres and change which neighbours are nearest.
    sq_norm = jnp.sum(flat**2, axis=-1)
    gram = jnp.matmul(flat, flat.T, precision=jax.lax.Precision.HIGHEST)
    sq_dist = jnp.maximum(sq_norm[:, None] + sq_norm[None, :] - 2.0 * gram, 0.0)
    sq_dist = jnp.where(jnp.eye(flat.shape[0], dtype=bool), jnp.inf, sq_dist)
    neg_sq_dist, nearest = smallest_per_row(sq_dist, cfg.neighbours)
    distance = jnp.maximum(jnp.sqrt(-neg_sq_dist), cfg.neighbour_distance_floor)
    return jnp.sum(own_risk_cost[nearest] / distance, axis=-1)


def candidate_rewards(
    pose: jnp.ndarray, failure_prob: jnp.ndarray, goal_xy: jnp.ndarray, cfg: RewardConfig
) -> Rewards:
    """Scores K predicted futures.

    Args:
      pose: [K, T, 4] (x, y, sin yaw, cos yaw), robot frame at t0.
      failure_prob: [K, T] in [0, 1].
      goal_xy: [2] m, robot frame at t0.

    Returns:
      Rewards with [K] fields.
    """
    if pose.shape[0] <= cfg.neighbours:
        raise ValueError(
            f"{pose.shape[0]} candidates cannot each have {cfg.neighbours} neighbours; "
            "use a larger population or fewer RewardConfig.neighbours"
        )
    path_xy = pose[..., :2]
    goal = pose_cost(path_xy[:, -1], goal_xy, cfg)
    if cfg.path_weight:
        goal = goal + cfg.path_weight * jnp.mean(jnp.linalg.norm(path_xy - goal_xy, axis=-1), axis=-1)
    risk = risk_cost(failure_prob, cfg)
    neighbours = neighbour_cost(path_xy, risk, cfg)
    return Rewards(reward=-(goal + risk + neighbours), pose_cost=goal, risk_cost=risk, neighbour_cost=neighbours)
