"""`bench collect`'s figures from its measurements: interleaved pairs give a median ratio with its spread."""

import pytest

from fdm_jax.data.bench import Rate, ratio_summary


def test_ratio_summary_is_the_median_of_the_pairs_with_their_range():
    ceilings = [Rate(100.0, 1.0, 2.0), Rate(100.0, 2.0, 2.0), Rate(100.0, 1.0, 2.0)]
    loops = [Rate(80.0, 1.0, 2.0), Rate(60.0, 2.0, 4.0), Rate(70.0, 1.0, 2.0)]
    summary = ratio_summary(ceilings, loops)
    # A pair measured while the machine was slow (the second) keeps its ratio: that is why pairs interleave.
    assert summary["closed_loop_ratio"] == pytest.approx(0.7)
    assert summary["closed_loop_ratio_range"] == pytest.approx([0.6, 0.8])
    assert summary["closed_loop_cpu_ratio"] == pytest.approx(0.7)
    assert summary["ceiling_steps_per_s"] == pytest.approx(100.0)
    assert summary["steps_per_s"] == pytest.approx(70.0)
    assert summary["repeats"] == 3
