"""Approach styles: how play came to an instruction's interaction (gripper, heading, offset), learnt from the
labels, saved beside an affordance run, looked up for the nearest instruction; a damaged file is ignored."""

import numpy as np

from hulc2_app.affordance.approach_style import (
    STYLES,
    StyleTable,
    approach_styles,
    common_heading,
    read_styles,
    write_styles,
)
from hulc2_app.affordance.dataset import Samples


def test_a_heading_is_kept_only_where_play_agrees_on_it():
    assert abs(common_heading([0.0] * 7 + [1.6] * 3)) < 1e-9
    assert common_heading([0.0, 1.0, 2.0, 3.0, -1.5]) is None
    assert abs(abs(common_heading([3.1, -3.1, 3.12, 0.5])) - np.pi) < 0.05  # agreement across the wrap at pi
    assert common_heading([]) is None


def _samples(rows):
    n = len(rows)
    texts = [r[0] for r in rows]
    return Samples(np.zeros(n, int), np.arange(n), np.zeros((n, 2), np.float32), np.ones(n, np.float32), texts,
                   np.arange(n), [(t,) for t in texts], np.array([r[1] for r in rows], np.float32),
                   np.array([r[2] for r in rows], np.float32), np.array([r[3] for r in rows], np.float32),
                   np.zeros((n, 3)))


def test_styles_take_the_majority_gripper_and_the_median_offset_per_instruction():
    styles = approach_styles(_samples([
        ("press the button", -1.0, 0.0, [0, 0, 0.05]), ("press the button", -1.0, 0.02, [0, 0, 0.06]),
        ("press the button", 1.0, 2.0, [0, 0, 0.07]), ("lift the block", 1.0, 0.3, [0, 0, 0.05]),
        ("lift the block", 1.0, 2.5, [0.01, 0, 0.04]),
    ]))
    assert styles["press the button"]["gripper"] == -1.0 and styles["press the button"]["offset"] == [0, 0, 0.06]
    assert abs(styles["press the button"]["yaw"] - 0.01) < 1e-6 and styles["lift the block"]["yaw"] is None
    assert styles["lift the block"] == {"gripper": 1.0, "yaw": None, "offset": [0.005, 0.0, 0.045], "labels": 2}


class _Words:
    """A sentence encoder stand-in: each known text a fixed unit vector."""

    vectors = {"press the button": [1, 0, 0], "lift the block": [0, 1, 0], "push the button": [0.9, 0.1, 0]}

    def encode(self, texts):
        v = np.array([self.vectors[t] for t in texts], np.float32)
        return v / np.linalg.norm(v, axis=1, keepdims=True)


def test_a_saved_run_gives_the_nearest_instructions_style_and_a_damaged_file_none(tmp_path):
    write_styles(tmp_path, {"press the button": {"gripper": -1.0, "yaw": 0.0, "offset": [0, 0, 0.05], "labels": 3},
                            "lift the block": {"gripper": 1.0, "yaw": None, "offset": None, "labels": 2},
                            "broken": {"gripper": -1.0, "yaw": None, "offset": [9, 0, 0], "labels": 1}})
    styles = read_styles(tmp_path)
    assert set(styles) == {"press the button", "lift the block"}  # an offset of 9 m is a damaged entry
    table = StyleTable(styles, _Words())
    style = table.nearest(_Words().encode(["push the button"])[0])
    assert (style.text, style.gripper, style.offset) == ("press the button", -1.0, (0.0, 0.0, 0.05))
    assert 0.99 < style.similarity <= 1.0
    for damaged in ("not json", '{"styles": [1, 2]}', '["a list"]'):
        (tmp_path / STYLES).write_text(damaged)
        assert read_styles(tmp_path) == {}
    assert StyleTable({}, _Words()).nearest(np.ones(3)) is None
