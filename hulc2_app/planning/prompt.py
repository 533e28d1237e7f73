"""The few-shot prompt in the HULC++ paper's format, its state line read off the live scene.

Each example is a `state = {...}` line, the instruction as a `# ...` comment and one skill call per line,
ended by the stop marker; the live scene's block follows with its instruction and the model completes
the calls (temperature 0). The paper typed the scene description by hand and names this as a limitation
(the description may not match the scene); here the state line is made from the symbolic state the
simulation reports, for the examples and the live scene alike.
"""

from __future__ import annotations

from hulc2_app.planning.api import API_CALLS, PLACES, SIDES, STOP
from hulc2_app.sim.layout import BLOCKS, LIGHTS
from hulc2_app.tasks.symbolic import SymbolicState

HEADER = (
    "# Robot plans: each block gives the scene's state, an instruction, then one skill call per line.\n"
    "# Skills: " + ", ".join(f"{name}({', '.join(params)})" for name, params in API_CALLS.items()) + "\n"
    f"# obj/on: {', '.join(repr(f'{b}_block') for b in BLOCKS)}; loc: {', '.join(map(repr, PLACES))}; "
    f"color: {', '.join(map(repr, LIGHTS))}; side/direction: {', '.join(map(repr, SIDES))}\n"
    "# push_button toggles its light; pick_and_place and stack pick the block up themselves.\n"
)


def state_dict(state: SymbolicState) -> dict[str, str]:
    """The scene as the prompt states it: drawer, sliding door, each light, where each block is."""
    out = {"drawer": "open" if state.drawer_open else "closed",
           "sliding_door": "left" if state.slider_left else "right"}
    out |= {f"{c}_light": "on" if state.lights[c] else "off" for c in LIGHTS}
    for b in BLOCKS:
        place = state.location[b]
        out[f"{b}_block"] = ("gripper" if place == "robot" else f"on {state.stacked_on[b]}_block"
                             if b in state.stacked_on else place)
    return out


def state_line(state: SymbolicState) -> str:
    return format_state(state_dict(state))


def format_state(described: dict[str, str]) -> str:
    return f"state = {described!r}"


def _example(drawer: str, door: str, lights: tuple[str, str, str], blocks: tuple[str, str, str],
             instruction: str, calls: tuple[str, ...]) -> str:
    described = {"drawer": drawer, "sliding_door": door}
    described |= {f"{c}_light": v for c, v in zip(LIGHTS, lights, strict=True)}
    described |= {f"{b}_block": v for b, v in zip(BLOCKS, blocks, strict=True)}
    return "\n".join((format_state(described), f"# {instruction}.", *calls, STOP))


# The few-shot examples: each call grounded in its state as the offline planner would write it.
EXAMPLES = (
    _example("closed", "right", ("on", "off", "on"), ("table", "table", "container"),
             "turn off all the lights", ('push_button("red")', 'push_button("blue")')),
    _example("closed", "left", ("off", "off", "off"), ("table", "slider", "table"),
             "put the red block in the drawer and then close it",
             ("open_drawer()", 'pick_and_place("red_block", "drawer")', "close_drawer()")),
    _example("open", "right", ("off", "on", "off"), ("on blue_block", "table", "drawer_top"),
             "tidy up the workspace and turn off the lights",
             ("unstack()", 'pick_and_place("red_block", "drawer")', 'pick_and_place("blue_block", "slider")',
              "close_drawer()", 'push_button("green")')),
    _example("closed", "right", ("off", "off", "off"), ("gripper", "table", "table"),
             "stack the blue block on the pink block, then slide the door to the left",
             ('place("container")', 'stack("blue_block", "pink_block")', 'move_slider("left")')),
)


def build_prompt(instruction: str, state: SymbolicState) -> str:
    """The completion prompt: header, examples, then the live state and the instruction."""
    text = instruction.strip().rstrip(".")
    return "\n\n".join((HEADER.rstrip("\n"), *EXAMPLES, f"{state_line(state)}\n# {text}.\n"))
