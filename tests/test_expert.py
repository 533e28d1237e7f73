from hulc2_app.tasks.catalog import CATALOG
from hulc2_app.tasks.expert import evaluate_expert


def test_scripted_expert_solves_every_task(physics_env):
    results = evaluate_expert(physics_env, trials=2, seed=11)
    assert set(results) == {t.name for t in CATALOG}
    failed = {name: [r.error for r in runs if not r.success] for name, runs in results.items()
              if not all(r.success for r in runs)}
    successes = sum(r.success for runs in results.values() for r in runs)
    assert successes >= 0.95 * 2 * len(CATALOG), failed
    assert all(any(r.success for r in runs) for runs in results.values()), failed
