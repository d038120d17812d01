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


def test_fine_tune_curves_from_scratch_and_from_a_trained_policy():
    from mlsh_envs.moving_bandits import MovingBanditsTasks
    from mlsh_learners.ppo_torch import PPOTorch
    from mlsh_tools.flat import FlatPolicy, fine_tune_curves

    tasks = MovingBanditsTasks()
    goals = [tasks.sample(np.random.default_rng(s)) for s in range(2)]
    kw = dict(envs=4, rollout_steps=200)
    curves = fine_tune_curves(tasks, PPOTorch, goals, 2, seeds=[5, 6], **kw)
    assert curves.shape == (2, 2) and np.isfinite(curves).all()
    by_hand = FlatPolicy(tasks, PPOTorch, seed=5, **kw)  # task 0 from scratch is this policy, seed 5
    np.testing.assert_array_equal(curves[0], [by_hand.iteration([goals[0]])[0] for _ in range(2)])
    by_hand.close()

    trained = FlatPolicy(tasks, PPOTorch, seed=0, **kw)
    trained.train_shared(2)
    start = FlatPolicy(tasks, PPOTorch, seed=5, **kw)
    start.policy.load_state(trained.policy.state())  # the shared policy's first iteration: its own weights
    expected = start.iteration([goals[0]])[0]
    tuned = fine_tune_curves(tasks, PPOTorch, goals[:1], 1, seeds=[5], start=trained, **kw)
    assert tuned[0, 0] == expected
    with pytest.raises(ValueError, match="one seed per task"):
        fine_tune_curves(tasks, PPOTorch, goals, 1, seeds=[1], **kw)
    for f in (trained, start):
        f.close()
