"""mlsh_core: the backend-neutral core of MLSH (numpy and gymnasium only)."""
from mlsh_core.learner import Learner, LearnerContext, LearnerSpec, check_learner_fits
from mlsh_core.rollout import Rollout, collect_rollout
from mlsh_core.tasks import TaskDefaults, TaskDistribution
from mlsh_core.views import View, gae, master_view, sub_policy_views

__all__ = ["Learner", "LearnerContext", "LearnerSpec", "Rollout", "TaskDefaults", "TaskDistribution", "View",
           "check_learner_fits", "collect_rollout", "gae", "master_view", "sub_policy_views"]
__version__ = "0.1.0"
