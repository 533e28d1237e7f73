from hulc2_app.tasks.catalog import get_task
from hulc2_app.tasks.chains import CHAIN_LENGTH, run_chains, sample_chains, success_rates
from hulc2_app.tasks.symbolic import apply_effects, satisfied, symbolic_from_layout


def test_thousand_chains_sample_reproducibly_from_one_seed():
    a = sample_chains(1000, seed=42)
    b = sample_chains(1000, seed=42)
    assert [c.tasks for c in a] == [c.tasks for c in b]
    assert [c.scene.blocks for c in a] == [c.scene.blocks for c in b]
    assert [c.tasks for c in sample_chains(20, seed=43)] != [c.tasks for c in a[:20]]


def test_chain_preconditions_hold_step_by_step_with_distinct_categories():
    for chain in sample_chains(300, seed=1):
        assert len(chain.tasks) == CHAIN_LENGTH
        tasks = [get_task(n) for n in chain.tasks]
        assert len({t.category for t in tasks}) == CHAIN_LENGTH
        state = symbolic_from_layout(chain.scene)
        for task in tasks:
            assert satisfied(state, task.requires), (chain.tasks, task.name)
            state = apply_effects(state, task.effects)


def test_scripted_expert_completes_chains_stopping_each_subtask_at_success(physics_env):
    """Each subtask ends the step the oracle sees it done, so the next one starts from a half-finished
    skill (an open hand around a released block, a block just lifted off a stack): the ceiling holds."""
    results = run_chains(physics_env, sample_chains(6, seed=5))
    rates, average = success_rates(results)
    assert rates == [1.0] * CHAIN_LENGTH and average == CHAIN_LENGTH, [(r.tasks, [x.reason for x in r.runs]) for r in results]
    assert all(run.reason is None and run.steps < 240 for r in results for run in r.runs)
