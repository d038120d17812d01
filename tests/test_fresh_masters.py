"""benchmarks/fresh_masters.py: fresh masters over a frozen φ, the same numbers for the same seed, options applied."""
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from fresh_masters import fresh_masters, parse_variant  # noqa: E402

from mlsh_core.trainer import MetaTrainer, RunConfig  # noqa: E402


def test_fresh_masters_are_deterministic_and_take_their_options(tmp_path):
    cfg = RunConfig(task="moving_bandits", groups=2, envs_per_group=2, rollout_steps=200, warmup=1, joint=1, seed=3,
                    total_steps=800, checkpoint_every=1)
    t = MetaTrainer(cfg, tmp_path)
    t.train()
    t.close()
    phi = {k: v.copy() for k, v in MetaTrainer.from_checkpoint(tmp_path).subs[0].parameters().items()}
    a = fresh_masters(tmp_path, [0, 1], {}, iterations=3, seed=0)
    b = fresh_masters(tmp_path, [0, 1], {}, iterations=3, seed=0)
    slow = fresh_masters(tmp_path, [0, 1], {"lr": 1e-6}, iterations=3, seed=0)
    assert all(a[k].shape == (3, 2) for k in ("return", "share0", "entropy"))
    assert all(np.array_equal(a[k], b[k], equal_nan=True) for k in a)
    assert ((a["share0"] >= 0) & (a["share0"] <= 1)).all()
    # a master that barely moves stays near the uniform choice; the run's master commits further
    assert abs(slow["entropy"][-1].mean() - np.log(2)) < abs(a["entropy"][-1].mean() - np.log(2))
    after = MetaTrainer.from_checkpoint(tmp_path).subs[0].parameters()
    assert all(np.array_equal(phi[k], after[k]) for k in phi)  # φ only read
    blind = fresh_masters(tmp_path, [0, 1], {"master_obs": "none"}, iterations=3, seed=0)
    # the variant reaches the masters: blind ones see a constant, so their policies differ from the start
    # (here both commit to the same sub-policies within an iteration, so the shares alone need not differ)
    assert not np.array_equal(blind["entropy"][0], a["entropy"][0])
    assert parse_variant("paper=clip_coef=0.2,lr=0.01") == ("paper", {"clip_coef": 0.2, "lr": 0.01})
    assert parse_variant("run=") == ("run", {})
