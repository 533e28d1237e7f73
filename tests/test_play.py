import collections

import numpy as np

from hulc2_app.tasks.catalog import TASKS
from hulc2_app.tasks.play import home_pose, scripted_play


def test_one_minute_of_reset_free_play(physics_env):
    seen, tcp_after = [], []

    def on_event(event):
        seen.append(event)
        tcp_after.append(physics_env.tcp_pose()[0])

    report = scripted_play(physics_env, steps=900, seed=3, on_event=on_event)
    assert report.steps == 900
    assert report.attempted >= 8 and report.events == seen
    assert report.succeeded >= 0.8 * report.attempted
    assert report.blocks_lost == []
    for event in report.events:
        assert event.task in TASKS and 0 <= event.start_step < event.end_step <= 900
    assert all(a.end_step <= b.start_step for a, b in zip(report.events, report.events[1:], strict=False))
    # Play finishes each skill past the oracle's success (release, rise): the hand ends clear of the
    # table, not on the button or at the block where the task was first seen done.
    for event, tcp in zip(report.events, tcp_after, strict=True):
        if event.success and event.end_step < 900:
            assert tcp[2] > 0.09, (event, tcp)


def test_play_rests_at_home_and_spreads_over_the_tasks(physics_env):
    """Ten simulated minutes: the arm is at its home pose (where every evaluation starts) in a share of the
    frames, and the tasks done least are drawn first, so most of the catalog is done and none dominates."""
    tcp = []
    report = scripted_play(physics_env, steps=9000, seed=4, on_step=lambda a, o, i: tcp.append(o["robot_obs"][:3]))
    home = home_pose(physics_env)[0]
    share = float(np.mean(np.linalg.norm(np.array(tcp) - home, axis=1) < 0.03))
    attempts = collections.Counter(e.task for e in report.events)
    assert share >= 0.04, share
    assert len(attempts) >= 36 and max(attempts.values()) <= 7, attempts
    assert report.succeeded >= 0.95 * report.attempted and report.blocks_lost == []
