from hulc2_app.tasks.catalog import TASKS
from hulc2_app.tasks.play import scripted_play


def test_one_minute_of_reset_free_play(physics_env):
    seen = []
    report = scripted_play(physics_env, steps=900, seed=3, on_event=seen.append)
    assert report.steps == 900
    assert report.attempted >= 8 and report.events == seen
    assert report.succeeded >= 0.8 * report.attempted
    assert report.blocks_lost == []
    for event in report.events:
        assert event.task in TASKS and 0 <= event.start_step < event.end_step <= 900
    assert all(a.end_step <= b.start_step for a, b in zip(report.events, report.events[1:], strict=False))
