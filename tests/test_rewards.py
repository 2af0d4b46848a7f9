"""The planner's reward terms on constructed candidates."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from fdm_jax.plan.mppi import MPPIConfig
from fdm_jax.plan.planners import without_risk
from fdm_jax.plan.rewards import RewardConfig, candidate_rewards, neighbour_cost, pose_cost, risk_cost

CFG = RewardConfig()


def straight_paths(lateral_offsets, horizon=10, length=3.0):
    """[K, T, 4] poses of straight paths along x, each shifted sideways by its offset (m)."""
    x = np.linspace(length / horizon, length, horizon)
    pose = np.zeros((len(lateral_offsets), horizon, 4), np.float32)
    pose[..., 0] = x
    pose[..., 1] = np.asarray(lateral_offsets, np.float32)[:, None]
    pose[..., 3] = 1.0
    return jnp.asarray(pose)


def test_pose_cost_is_ten_per_metre_with_a_pull_inside_delta_pose():
    goal = jnp.array([1.0, 0.0])
    terminal = jnp.array([[3.0, 0.0], [1.2, 0.0], [1.0, 0.3], [1.0, 0.0]])
    cost = np.asarray(pose_cost(terminal, goal, CFG))
    # 2 m away: 10 * 2; 0.2 m: inside the 0.3 m pull radius, 10 * 0.2 * 0.1; exactly 0.3 m: no pull.
    np.testing.assert_allclose(cost, [20.0, 0.2, 3.0, 0.0], rtol=1e-5, atol=1e-6)


def test_pull_makes_the_cost_jump_at_the_threshold():
    goal = jnp.zeros(2)
    inside, outside = pose_cost(jnp.array([[0.299, 0.0], [0.301, 0.0]]), goal, CFG)
    assert outside > 5 * inside


def test_risk_cost_charges_any_step_above_the_threshold():
    prob = jnp.array([[0.0] * 9 + [0.51], [0.5] * 10, [0.9] + [0.0] * 9, [0.1] * 10])
    np.testing.assert_array_equal(np.asarray(risk_cost(prob, CFG)), [1000.0, 0.0, 1000.0, 0.0])


def test_risk_steps_count_only_the_first_steps():
    prob = jnp.array([[0.0] * 9 + [0.51], [0.0, 0.0, 0.9] + [0.0] * 7])
    short = dataclasses.replace(CFG, risk_steps=3)
    np.testing.assert_array_equal(np.asarray(risk_cost(prob, short)), [0.0, 1000.0])


def test_a_risk_grade_ranks_risky_candidates_by_their_highest_probability():
    prob = jnp.array([[0.0] * 9 + [0.6], [0.9] + [0.0] * 9, [0.5] * 10])
    graded = dataclasses.replace(CFG, risk_grade=100.0)
    # Safe candidates stay free; risky ones cost lambda_risk plus the grade times their highest probability.
    np.testing.assert_allclose(np.asarray(risk_cost(prob, graded)), [1060.0, 1090.0, 0.0], rtol=1e-6)
    paths, goal = straight_paths([1.0, 0.0, 2.0]), jnp.array([3.0, 0.0])
    flat = candidate_rewards(paths, prob, goal, dataclasses.replace(CFG, neighbours=0)).reward
    ranked = candidate_rewards(paths, prob, goal, dataclasses.replace(graded, neighbours=0)).reward
    # Of the two risky candidates the flat cost prefers the one nearer the goal, the grade the less risky one
    # 1 m farther off; the safe candidate beats both either way.
    assert flat[1] > flat[0] and ranked[0] > ranked[1]
    assert flat[2] > flat[1] and ranked[2] > ranked[0]
    # The risk-term ablation drops the grade too: no candidate costs anything for its risk.
    ablated = without_risk(MPPIConfig(rewards=graded)).rewards
    np.testing.assert_array_equal(np.asarray(risk_cost(prob, ablated)), [0.0, 0.0, 0.0])


def brute_force_neighbour_cost(path_xy, own, q, floor):
    flat = np.asarray(path_xy).reshape(len(path_xy), -1)
    out = []
    for i in range(len(flat)):
        dist = np.linalg.norm(flat - flat[i], axis=-1)
        dist[i] = np.inf
        nearest = np.argsort(dist)[:q]
        out.append(np.sum(np.asarray(own)[nearest] / np.maximum(dist[nearest], floor)))
    return np.array(out)


def test_neighbour_cost_sums_the_q_nearest_risk_costs_over_their_distance():
    offsets = [0.0, 0.5, 1.0, 3.0, 10.0]
    pose = straight_paths(offsets)
    own = jnp.array([1000.0, 0.0, 0.0, 0.0, 0.0])  # only the path at y = 0 is risky
    cfg = RewardConfig(neighbours=2)
    cost = np.asarray(neighbour_cost(pose[..., :2], own, cfg))
    # Paths differ by a constant lateral offset d at all 10 steps: flattened distance d * sqrt(10).
    step = 0.5 * np.sqrt(10.0)
    assert cost[1] == pytest.approx(1000.0 / step, rel=1e-4)  # neighbours: y=0 (risky) and y=1
    assert cost[2] == pytest.approx(1000.0 / (2 * step), rel=1e-4)  # neighbours: y=0.5 and y=0
    assert cost[0] == 0.0  # its own risk is not its neighbour's
    assert cost[3] == 0.0 and cost[4] == 0.0  # the risky path is not among their 2 nearest
    np.testing.assert_allclose(cost, brute_force_neighbour_cost(pose[..., :2], own, 2, cfg.neighbour_distance_floor),
                               rtol=1e-4)


def test_neighbour_cost_matches_brute_force_on_random_paths():
    rng = np.random.default_rng(0)
    path_xy = jnp.asarray(rng.normal(size=(40, 10, 2)).cumsum(axis=1), jnp.float32)
    own = jnp.asarray(np.where(rng.random(40) < 0.3, 1000.0, 0.0), jnp.float32)
    np.testing.assert_allclose(
        np.asarray(neighbour_cost(path_xy, own, CFG)),
        brute_force_neighbour_cost(path_xy, own, CFG.neighbours, CFG.neighbour_distance_floor),
        rtol=1e-3,
    )


def test_a_duplicate_of_a_risky_path_costs_a_bounded_amount():
    pose = straight_paths([0.0, 0.0, 2.0, 4.0])
    own = jnp.array([1000.0, 0.0, 0.0, 0.0])
    cost = np.asarray(neighbour_cost(pose[..., :2], own, RewardConfig(neighbours=1)))
    assert cost[1] == pytest.approx(1000.0 / CFG.neighbour_distance_floor)


def test_candidate_rewards_total_is_minus_the_sum_of_the_costs():
    pose = straight_paths([0.0, 0.5, 1.0, 3.0, 10.0])
    prob = jnp.zeros((5, 10)).at[0, 4].set(0.8)
    rewards = candidate_rewards(pose, prob, jnp.array([3.0, 0.5]), CFG)
    np.testing.assert_allclose(
        np.asarray(rewards.reward),
        -np.asarray(rewards.pose_cost + rewards.risk_cost + rewards.neighbour_cost),
        rtol=1e-6,
    )
    assert float(rewards.risk_cost[0]) == 1000.0


def test_the_neighbour_term_prefers_a_path_away_from_a_risky_one():
    # The path at y = 0.5 ends on the goal but runs 0.5 m beside a risky path; y = 10 is far from it.
    pose = straight_paths([0.0, 0.5, 1.0, 3.0, 10.0])
    prob = jnp.zeros((5, 10)).at[0, 4].set(0.8)
    goal = jnp.array([3.0, 0.5])
    with_neighbours = candidate_rewards(pose, prob, goal, CFG)
    without = candidate_rewards(pose, prob, goal, RewardConfig(neighbours=0))
    assert int(np.argmax(np.asarray(without.reward))) == 1
    assert int(np.argmax(np.asarray(with_neighbours.reward))) == 4


def test_too_few_candidates_for_the_neighbours_is_an_error():
    with pytest.raises(ValueError, match="neighbours"):
        candidate_rewards(straight_paths([0.0, 1.0, 2.0]), jnp.zeros((3, 10)), jnp.zeros(2), CFG)


@pytest.mark.parametrize("field, value", [("risk_threshold", 1.5), ("neighbours", -1), ("pose_weight", -1.0),
                                          ("risk_steps", 0), ("risk_grade", -1.0)])
def test_bad_reward_config_is_rejected(field, value):
    with pytest.raises(ValueError, match=field):
        RewardConfig(**{field: value})


def test_blockwise_smallest_per_row_equals_top_k_including_ties():
    import jax
    import jax.numpy as jnp

    from fdm_jax.plan.rewards import smallest_per_row

    values = jnp.round(jax.random.uniform(jax.random.key(3), (100, 100)) * 20)  # many ties
    got_values, got_index = smallest_per_row(values, 4)
    want_values, want_index = jax.lax.top_k(-values, 4)
    np.testing.assert_array_equal(got_values, want_values)
    np.testing.assert_array_equal(got_index, want_index)


def test_the_path_term_prefers_the_candidate_that_gets_close_early():
    early, late = np.zeros((10, 4), np.float32), np.zeros((10, 4), np.float32)
    early[:, 0] = 3.0  # at the goal from the first step on
    late[:, 0] = np.linspace(0.3, 3.0, 10)  # arrives at the last step
    pose = jnp.asarray(np.stack([early, late, late, late, late]))
    goal, prob = jnp.array([3.0, 0.0]), jnp.zeros((5, 10))
    terminal_only = np.asarray(candidate_rewards(pose, prob, goal, CFG).reward)
    assert terminal_only[0] == terminal_only[1]  # the paper's reward cannot tell them apart
    with_path = np.asarray(candidate_rewards(pose, prob, goal, RewardConfig(path_weight=1.0)).reward)
    # late's distance to the goal over the steps: 2.7 m falling to 0, a mean of 1.35 m
    np.testing.assert_allclose(terminal_only[1] - with_path[1], np.mean(3.0 - late[:, 0]), rtol=1e-5)
    assert with_path[0] > with_path[1]
