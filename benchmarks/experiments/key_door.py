"""Key-Door: Moving Bandits with a key to visit before the correct goal pays (100-step episodes).
MLSH against the shared policy and a single policy (``--methods`` adds RL² and the ablations).

    python benchmarks/paper.py key_door [--seeds 0 1 2 3 4] [--total-steps 2000000] [--out runs/paper]

The paper gives no settings for Key-Door; ours are Moving Bandits' (the settings that work there),
with K=3 (key, goal 1, goal 2) and 20 envs per group (a 2000-step batch is 20 episodes). The
protocol is Moving Bandits': the same meta-training env steps for every method, then 20 unseen tasks
(seed 12345), 9 iterations of 2000 env steps each, as a fraction of the oracle (walk to the key,
then straight to the correct goal).
"""
from __future__ import annotations

from experiments.moving_bandits import methods, run_experiment

# MLSH on Key-Door: Moving Bandits' settings (the task's own defaults are the paper's Moving Bandits row)
MLSH = {"warmup": 2, "master_opts": {"clip_coef": 1.0, "lr": 0.03}}

SETTINGS_TEXT = """
Settings (ours; the paper states none for Key-Door): K=3, N=10, U=1, D=2000 per group-iteration, G=8
groups (staggered, balanced task sampling), 20 envs per group, 10% random master choices in
training, W=2 and master PPO clip 1.0, lr 0.03 (Moving Bandits' working settings), sub-policies PPO
2x64 lr 3e-4. Shared and single: PPO 2x64, lr 3e-4, policy-head gain 0.01, batches of D per task.
Every method: the same meta-training env steps; evaluation on 20 unseen tasks (seed 12345), 9
iterations of 2000 env steps each. Probe: each sub-policy forced for whole episodes, the point (key,
goal 1, goal 2) its macro steps end nearest most often.
"""


def main(argv: list[str] | None = None) -> int:
    names = list(methods(MLSH))
    return run_experiment("key_door", "Key-Door", MLSH, names, argv, 2_000_000, SETTINGS_TEXT,
                          default_methods=["mlsh", "single", "shared"], doc=__doc__)
