"""Meta-loop schedule: exact warmup and joint counts, fresh masters, staggering."""
import numpy as np

from conftest import CountTasks, ScriptedLearner, make_learner
from mlsh_core import schedule
from mlsh_core.group import Group


def test_stagger_offsets_spread_over_one_cycle():
    assert schedule.stagger_offsets(8, 9, 1) == [0, 1, 2, 3, 5, 6, 7, 8]
    assert schedule.stagger_offsets(3, 2, 1, stagger=False) == [0, 0, 0]
    assert schedule.stagger_offsets(1, 20, 30) == [0]


def test_phase_and_finish():
    assert [schedule.phase(i, 3) for i in range(5)] == ["warmup"] * 3 + ["joint"] * 2
    assert not schedule.task_finished(4, 3, 2) and schedule.task_finished(5, 3, 2)


def _group(first_warmup=2, seed=0):
    masters = []

    def make_master(index, s):
        m = make_learner("master")
        m.seed = s
        masters.append(m)
        return m

    g = Group(0, CountTasks(), make_master, envs=2, steps_per_iteration=12, macro_duration=3, warmup=2, joint=3,
              first_warmup=first_warmup, random_choice_prob=0.0, switch_mode="truncate", gamma=0.99, lam=0.95,
              seed=seed)
    return g, masters


def test_exact_warmup_and_joint_counts_and_a_fresh_master_per_task():
    g, masters = _group(first_warmup=4)  # first task lengthened by a stagger offset of 2
    subs = [make_learner(), make_learner()]
    phases, tasks = [], []
    for _ in range(4 + 3 + 2 * (2 + 3)):
        res = g.run_iteration(subs)
        phases.append(res.phase)
        tasks.append(res.task_count)
    assert phases == ["warmup"] * 4 + ["joint"] * 3 + (["warmup"] * 2 + ["joint"] * 3) * 2
    assert tasks == [1] * 7 + [2] * 5 + [3] * 5
    assert len(masters) == 4  # one master per task (the 4th was started after the last iteration)
    assert len({id(m) for m in masters}) == 4
    assert all(len(m.views) == n for m, n in zip(masters, [7, 5, 5, 0]))  # each master updated on its task only


def test_sub_views_only_in_joint_phase_and_subs_act_in_training_mode_only_then():
    g, _ = _group()
    seen = []

    class Spy(ScriptedLearner):
        def act(self, obs, env_ids, training):
            seen.append(training)
            return super().act(obs, env_ids, training)

    subs = [Spy(s.observation_space, s.action_space, s.context, {}, 0) for s in (make_learner(), make_learner())]
    r1 = g.run_iteration(subs)
    first = list(seen)
    seen.clear()
    g.run_iteration(subs)
    r3 = g.run_iteration(subs)
    assert r1.phase == "warmup" and r1.sub_views == [] and not any(first)
    assert r3.phase == "joint" and len(r3.sub_views) == 2 and all(seen[-4:])
    assert sum(len(v) for v in r3.sub_views) == r3.env_steps == 12


def test_group_state_round_trip_continues_identically():
    a, _ = _group(seed=3)
    subs = [make_learner(), make_learner()]
    for _ in range(3):
        a.run_iteration(subs)
    b, _ = _group(seed=99)
    b.load_state(a.state())
    ra, rb = a.run_iteration(subs), b.run_iteration(subs)
    assert (ra.task, ra.phase, ra.iteration_in_task, ra.task_count) == (rb.task, rb.phase, rb.iteration_in_task,
                                                                        rb.task_count)
    assert a.rng.integers(1 << 30) == b.rng.integers(1 << 30)


def test_balanced_task_sampling_deals_every_task_before_repeating():
    from mlsh_core.tasks import TaskSampler
    from mlsh_envs.four_rooms import FourRoomsUniformTasks
    from mlsh_envs.moving_bandits import MovingBanditsTasks

    s = TaskSampler(MovingBanditsTasks(), np.random.default_rng(0))
    draws = [s() for _ in range(10)]
    assert all(sorted(draws[i:i + 2]) == [0, 1] for i in range(0, 10, 2))
    s = TaskSampler(FourRoomsUniformTasks(), np.random.default_rng(0))
    assert len({s() for _ in range(103)}) == 103
    indep = TaskSampler(MovingBanditsTasks(), np.random.default_rng(0), "independent")
    assert set(indep() for _ in range(50)) == {0, 1}
    restored = TaskSampler(MovingBanditsTasks(), np.random.default_rng(5))
    s = TaskSampler(MovingBanditsTasks(), np.random.default_rng(1))
    s()
    restored.load_state(s.state())
    assert [restored() for _ in range(7)] == [s() for _ in range(7)]


def test_stratified_task_sampling_keeps_the_groups_spread_over_strata():
    import pytest

    from mlsh_core.tasks import TaskSampler
    from mlsh_envs.ant import AntTwowalkTasks
    from mlsh_envs.moving_bandits import MovingBanditsTasks

    tasks = AntTwowalkTasks()
    s = TaskSampler(tasks, np.random.default_rng(0), "stratified", groups=4)
    edges = [tasks.stratum(s()) for _ in range(40)]
    # every 4 consecutive deals (the 4 groups' current tasks, staggered groups finishing in deal order)
    assert all(edges[i:i + 4].count("top") == 2 for i in range(37))
    # independent draws over the same 40 deals do put 3 or 4 groups on one edge somewhere
    indep = TaskSampler(tasks, np.random.default_rng(0), "independent")
    ind_edges = [tasks.stratum(indep()) for _ in range(40)]
    assert any(ind_edges[i:i + 4].count("top") in (0, 1, 3, 4) for i in range(37))
    # within a stratum, every task is dealt before one repeats
    s = TaskSampler(tasks, np.random.default_rng(1), "stratified", groups=4)
    tops = [tuple(t) for t in (s() for _ in range(12)) if tasks.stratum(t) == "top"]
    assert len(set(tops[:3])) == 3
    restored = TaskSampler(tasks, np.random.default_rng(9), "stratified", groups=4)
    restored.load_state(s.state())
    assert [restored() for _ in range(9)] == [s() for _ in range(9)]
    # by default each task is its own stratum: Moving Bandits' two goals alternate between 2 groups
    mb = TaskSampler(MovingBanditsTasks(), np.random.default_rng(0), "stratified", groups=2)
    draws = [mb() for _ in range(10)]
    assert all(draws[i] != draws[i + 1] for i in range(9))

    class Continuous(MovingBanditsTasks):
        def task_set(self):
            return None

    with pytest.raises(ValueError, match="needs a finite task set.*balanced or independent"):
        TaskSampler(Continuous(), np.random.default_rng(0), "stratified", groups=4)
