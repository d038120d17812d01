"""Flat baselines on the shared rollout: a fixed-choice master makes a one-sub hierarchy a flat policy."""
import numpy as np
import pytest

pytest.importorskip("torch")
pytestmark = pytest.mark.torch


def test_flat_policy_iteration_trains_on_every_step_and_reports_returns():
    from mlsh_envs.moving_bandits import MovingBanditsTasks
    from mlsh_learners.ppo_torch import PPOTorch
    from mlsh_tools.flat import FlatPolicy

    flat = FlatPolicy(MovingBanditsTasks(), PPOTorch, envs=8, rollout_steps=400, seed=0, groups=2)
    before = {k: v.copy() for k, v in flat.policy.parameters().items()}
    seen = []
    flat.train_shared(2, on_iteration=lambda i, rets: seen.append(rets))
    assert len(seen) == 2 and all(len(r) == 2 and np.isfinite(r).all() for r in seen)
    after = flat.policy.parameters()
    assert any(not np.array_equal(before[k], after[k]) for k in before)
    flat.close()
