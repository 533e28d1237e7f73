"""Counterfactual instructions: the same sentence with its colour word naming another object.

Play data labels a frame only with what the robot did next, and the gripper is usually already on
its way there, so a model can find the target from the arm alone and ignore the words. The same
frame with "blue" for "red" must point somewhere else: training makes the true instruction likelier
at the label than the recoloured one (model.counterfactual_loss). Only a colour word directly before
a noun of a known kind is changed, and only to the colours that kind has in the scene.
"""

from __future__ import annotations

import re

from hulc2_app.sim.layout import BLOCKS, LIGHTS

COLOURS_OF = {"block": BLOCKS, "cube": BLOCKS, "light": LIGHTS, "lamp": LIGHTS, "LED": LIGHTS, "button": LIGHTS}
_PATTERN = re.compile(r"\b(" + "|".join(sorted(set(BLOCKS) | set(LIGHTS))) + r")\s+(" + "|".join(COLOURS_OF) + r")\b")


def counterfactuals(text: str) -> list[str]:
    """The instruction recoloured, once per other colour of its first coloured object's kind (every
    mention of that colour changes: "press the red button to switch the red light on")."""
    match = _PATTERN.search(text)
    if match is None:
        return []
    colour, noun = match.groups()

    def recolour(other: str) -> str:
        return _PATTERN.sub(lambda m: f"{other} {m.group(2)}" if m.group(1) == colour else m.group(0), text)

    return [recolour(other) for other in COLOURS_OF[noun] if other != colour]
