"""Task presets: the default is the settings measured to work, "paper" is the paper's table."""
import pytest

from mlsh_core import registry
from mlsh_core.tasks import describe_presets, preset_opts, preset_settings
from mlsh_core.trainer import RunConfig


def _resolved(**kw):
    cfg = RunConfig(**{"task": "moving_bandits", **kw})
    return cfg.resolved(registry.load_task(cfg.task)())


def test_paper_preset_is_the_papers_table():
    cfg = _resolved(preset="paper")
    assert (cfg.num_subs, cfg.macro_duration, cfg.warmup, cfg.joint, cfg.rollout_steps) == (2, 10, 9, 1, 2000)
    assert cfg.master_opts == {} and cfg.sub_opts == {}  # the PPO learners' own defaults are the paper's
    assert cfg.total_steps == 2_000_000


@pytest.mark.torch
def test_paper_preset_learners_have_the_papers_rates_and_clip():
    pytest.importorskip("torch")
    from mlsh_core.trainer import MetaTrainer

    t = MetaTrainer(RunConfig(task="moving_bandits", preset="paper", groups=1, envs_per_group=2))
    master = t.make_master(0, 0)
    assert (master.config["lr"], master.config["clip_coef"]) == (0.01, 0.2)
    assert (t.subs[0].config["lr"], t.subs[0].config["clip_coef"]) == (3e-4, 0.2)
    t.close()


def test_default_preset_is_the_measured_settings_and_flags_win():
    cfg = _resolved()
    assert cfg.warmup == 2 and cfg.master_opts == {"clip_coef": 1.0, "lr": 0.03, "minibatch_size": 100}
    assert cfg.total_steps == 600_000 and cfg.sub_opts == {"num_minibatches": 5, "lr": 9e-4}
    assert _resolved(total_steps=2_000_000, sub_opts={"lr": 3e-4}).sub_opts == {"num_minibatches": 5, "lr": 3e-4}
    assert _resolved(master="ppo-jax").master_opts == {"clip_coef": 1.0, "lr": 0.03, "minibatch_size": 100}
    cfg = _resolved(warmup=5, master_opts={"lr": 0.1})
    assert cfg.warmup == 5 and cfg.master_opts == {"clip_coef": 1.0, "lr": 0.1, "minibatch_size": 100}
    # options tuned for PPO are not handed to another learner
    assert _resolved(master="dqn").master_opts == {}
    assert _resolved(task="four_rooms").warmup == 20  # a task without tuned settings: the paper's


def test_presets_are_idempotent_and_bad_names_are_refused():
    cfg = _resolved()
    assert cfg.resolved(registry.load_task("moving_bandits")()) == cfg
    with pytest.raises(ValueError, match="preset must be one of default, paper"):
        _resolved(preset="fast")
    d = registry.load_task("moving_bandits")().defaults
    assert preset_settings(d, "paper")["warmup"] == 9 and preset_opts(d, "paper", "master", "ppo-torch") == {}
    assert "W=2" in describe_presets(d) and "paper: W=9" in describe_presets(d)


@pytest.mark.torch
def test_a_saved_config_keeps_its_learner_options_when_the_tuned_ones_change(tmp_path):
    """A checkpoint's config is resolved: resuming it does not merge in tuned options that a later version
    of its task added (a Twowalk run from before its tuned master resumes with the paper's master)."""
    pytest.importorskip("torch")
    from mlsh_core import checkpoint
    from mlsh_core.trainer import CHECKPOINT_NAME, MetaTrainer

    t = MetaTrainer(RunConfig(task="moving_bandits", groups=1, envs_per_group=2, rollout_steps=20), tmp_path)
    assert t.cfg.opts_resolved and t.cfg.master_opts == {"clip_coef": 1.0, "lr": 0.03, "minibatch_size": 100}
    t.save()
    t.close()
    path = tmp_path / CHECKPOINT_NAME
    state = checkpoint.load(path)
    state["config"]["master_opts"] = {}  # as saved by a version whose task had no tuned master
    del state["config"]["opts_resolved"]  # ... and from before the field existed
    checkpoint.save(path, state)
    resumed = MetaTrainer.from_checkpoint(tmp_path)
    assert resumed.cfg.master_opts == {} and resumed.make_master(0, 0).config["lr"] == 0.01
    resumed.close()
