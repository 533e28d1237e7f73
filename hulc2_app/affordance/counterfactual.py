"""Counterfactual instructions: the same sentence naming another object of the scene.

Play data labels a frame only with what the robot did next, and the gripper is usually already on
its way there, so a model can find the target from the arm alone and ignore the words. The same
frame with another object named ("the blue block", or "the red light" for "the red block") must
point somewhere else: training makes the true instruction likelier at the label than the changed
one (model.counterfactual_loss). The first coloured object mentioned is replaced, with every other
mention of it ("press the red button to switch the red light on"), by each other object in turn.
"""

from __future__ import annotations

import re

from hulc2_app.sim.layout import BLOCKS, LIGHTS

NOUNS = {"block": ("block",), "light": ("light", "lamp", "button")}
OBJECTS = tuple((colour, "block") for colour in BLOCKS) + tuple((colour, "light") for colour in LIGHTS)
KIND_OF = {noun: kind for kind, nouns in NOUNS.items() for noun in nouns}
_PATTERN = re.compile(r"\b(" + "|".join(sorted(set(BLOCKS) | set(LIGHTS))) + r")\s+(" + "|".join(KIND_OF) + r")\b")


def counterfactuals(text: str) -> list[str]:
    """The instruction with its first coloured object replaced by each other object of the scene."""
    match = _PATTERN.search(text)
    if match is None:
        return []
    named = (match.group(1), KIND_OF[match.group(2)])

    def replace(other: tuple[str, str]) -> str:
        def swap(m: re.Match) -> str:
            if (m.group(1), KIND_OF[m.group(2)]) != named:
                return m.group(0)
            noun = m.group(2) if other[1] == named[1] else NOUNS[other[1]][0]
            return f"{other[0]} {noun}"

        return _PATTERN.sub(swap, text)

    return [replace(other) for other in OBJECTS if other != named]
