"""mlsh_core: the backend-neutral core of MLSH (numpy and gymnasium only), and its Python API.

    import mlsh_core as mlsh
    run = mlsh.Run(task="moving_bandits", total_steps=200_000, out="runs/demo")
    run.train(callback=lambda rows: False)      # return True to stop
    result = run.evaluate(tasks=5)               # fresh masters on unseen tasks, φ frozen
    hierarchy = mlsh.Hierarchy.load("runs/demo")  # φ alone, no env built
"""
__version__ = "0.1.0"

import os  # noqa: E402

# Acting multiplies a few rows by 64-wide layers thousands of times a second, in numpy: OpenBLAS's
# threads only add wake-ups there (a 2x64 MLP forward on 80 rows: 0.17 ms single-threaded, 0.28-0.59 ms
# with two threads). Effective only if numpy is not loaded yet (the ``mlsh`` command); an explicit
# OPENBLAS_NUM_THREADS wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from mlsh_core.api import Hierarchy, Run  # noqa: E402
from mlsh_core.evaluation import EvalResult  # noqa: E402
from mlsh_core.learner import Learner, LearnerContext, LearnerSpec, check_learner_fits  # noqa: E402
from mlsh_core.rollout import Rollout, collect_rollout  # noqa: E402
from mlsh_core.tasks import TaskDefaults, TaskDistribution  # noqa: E402
from mlsh_core.trainer import MetaTrainer, RunConfig, TrainingError  # noqa: E402
from mlsh_core.views import View, gae, master_view, sub_policy_views  # noqa: E402

__all__ = ["EvalResult", "Hierarchy", "Learner", "LearnerContext", "LearnerSpec", "MetaTrainer", "Rollout", "Run",
           "RunConfig", "TaskDefaults", "TaskDistribution", "TrainingError", "View", "check_learner_fits",
           "collect_rollout", "gae", "master_view", "sub_policy_views"]
