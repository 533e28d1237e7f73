"""`plan`: an abstract instruction as skill calls and catalog subtasks, from a seeded scene; `--execute` carries
the plan out in closed loop with an agent."""

from __future__ import annotations

import argparse

from hulc2_app.agent.kinds import AGENT_KINDS, agent_factory, kinds_help
from hulc2_app.cli.common import AddCommand, agent_checkpoints, llm_arguments, llm_config, loop_config, open_env
from hulc2_app.config import FOLDERS
from hulc2_app.policy.config import MAX_STEPS


def _plan(args: argparse.Namespace) -> dict:
    from hulc2_app.planning.closed_loop import observe, run_plan, seeded_scene
    from hulc2_app.planning.factory import make_planner
    from hulc2_app.planning.prompt import state_line
    from hulc2_app.tasks.chains import default_attempt

    llm = llm_config(args)
    planner = make_planner(args.backend, llm)
    make = None
    if args.execute:
        make = agent_factory(args.agent, *agent_checkpoints(args.agent, args))
    env = open_env(render=args.execute and AGENT_KINDS[args.agent].sees)
    try:
        env.reset(scene=seeded_scene(args.seed))
        out: dict = {"seed": args.seed}
        if llm is not None:
            out["llm"] = llm.public()
        if make is None:
            return out | planner.plan(args.instruction, observe(env)).to_dict()
        result = run_plan(env, planner, args.instruction, default_attempt(env, make(env, args.seed), args.max_steps),
                          loop_config(args))
        if not result.plans:
            from hulc2_app.planning.api import PlanError

            raise PlanError(result.stopped or "no plan")
        return out | result.plans[0].to_dict() | {"agent": args.agent, "execution": result.to_dict(),
                                                  "end": state_line(observe(env))}
    finally:
        env.close()


def add_commands(add: AddCommand) -> None:
    """Register this group's commands and their arguments."""
    p = add("plan", "an abstract instruction as skill calls in the HULC++ paper's API, each a catalog subtask with "
                    "its instruction, planned from the scene of a seed; --execute carries it out in closed loop", _plan)
    p.add_argument("instruction", help='e.g. "tidy up the workspace and turn off all the lights"')
    p.add_argument("--seed", type=int, default=0, help="draws the scene (as chains draw theirs)")
    llm_arguments(p)
    p.add_argument("--execute", action="store_true", help="carry the plan out, each subtask judged by the oracle")
    p.add_argument("--agent", choices=tuple(AGENT_KINDS), default="expert",
                   help="who carries it out (with --execute): " + kinds_help())
    p.add_argument("--models", default=FOLDERS.models, help="where the active checkpoints are")
    p.add_argument("--affordance", help="affordance run (default: the active one in --models)")
    p.add_argument("--policy", help="policy run (default: the active one in --models)")
    p.add_argument("--max-steps", type=int, default=MAX_STEPS, help="steps per subtask after the model-based approach")
