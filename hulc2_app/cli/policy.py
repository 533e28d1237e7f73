"""The policy's commands: train its gripper-camera encoder, train it, and evaluate it in rollouts."""

from __future__ import annotations

import argparse
import os
import sys
import time

from hulc2_app.cli.common import AddCommand, UsageError, say
from hulc2_app.config import FOLDERS, SimConfig
from hulc2_app.policy.config import (
    MAX_STEPS,
    STARTS,
    GripperEncoderConfig,
    GripperTrainConfig,
    PolicyConfig,
    PolicyTrainConfig,
    policy_configs,
)
from hulc2_app.training.settings import ConfigError, add_arguments, on_command_line, values_from


def _static_encoder(chosen: str | None, models: str) -> str:
    """The static camera's encoder: the chosen affordance run, else the active one (the Affordance tab's)."""
    if chosen:
        return chosen
    from hulc2_app.affordance.runs import active_run

    run = active_run(models)
    if run is None:
        raise UsageError(f"no usable affordance run in {models} to encode the static camera with; train one "
                         "(`train affordance`) or name one with --static-encoder")
    return str(run.path)


def _gripper_encoder(chosen: str | None, models: str) -> str:
    """The gripper camera's encoder: the chosen run, else the active one in models (the Train tab's choice, else
    the usable one with the lowest validation loss)."""
    if chosen:
        return chosen
    from hulc2_app.model_kinds import MODEL_KINDS

    run = MODEL_KINDS["gripper_encoder"].runs.active(models)
    if run is None:
        raise UsageError(f"no usable gripper-camera encoder in {models}; train one with `train gripper-encoder` or "
                         "name one with --gripper-encoder")
    return str(run.path)


def _train_gripper(args: argparse.Namespace) -> dict:
    from hulc2_app.annotate.auto import scan
    from hulc2_app.policy.gripper_encoder import train_gripper_encoder
    from hulc2_app.record.cache import CacheConfig, build_cache

    try:
        config = GripperTrainConfig(**values_from(args, GripperTrainConfig))
    except ConfigError as exc:
        raise UsageError(on_command_line(exc, GripperTrainConfig)) from None
    if not os.path.isdir(args.recordings):
        raise UsageError(f"no recordings folder at {args.recordings}")
    from hulc2_app.cli.common import open_store

    valid, skipped = scan(args.recordings, open_store(args.recordings))
    for entry in skipped:
        say(f"skipped {entry}", file=sys.stderr)
    sizes = CacheConfig(gripper_size=GripperEncoderConfig().image_size)
    caches = [build_cache(s.path, FOLDERS.cache_root(args.recordings), sizes) for s in valid]
    out = args.out or os.path.join(FOLDERS.models, f"gripper-encoder-{time.strftime('%Y%m%d-%H%M%S')}")
    best = train_gripper_encoder(caches, out, config, log=sys.stderr if args.json else sys.stdout)
    return {"checkpoint": out, "best": best}


def _train(args: argparse.Namespace) -> dict | None:
    try:  # before torch loads: a bad number is refused at once
        config, train_config = policy_configs(values_from(args, PolicyTrainConfig, PolicyConfig))
    except ConfigError as exc:
        raise UsageError(on_command_line(exc, PolicyTrainConfig, PolicyConfig)) from None
    from hulc2_app.policy.train import train_policy

    features = None
    if config.obs == "vision":
        from hulc2_app.policy.encoders import FeatureEncoders

        features = FeatureEncoders.load(_static_encoder(args.static_encoder, args.models),
                                        _gripper_encoder(args.gripper_encoder, args.models))
    out = args.out or os.path.join(args.models, f"policy-{time.strftime('%Y%m%d-%H%M%S')}")
    best = train_policy(args.recordings, out, config, train_config, log=sys.stderr if args.json else sys.stdout,
                        features=features)
    if not best:
        return None  # a rank other than 0 under torchrun: rank 0 reports the run
    return {"checkpoint": out, "best": best}


def _evaluate(args: argparse.Namespace) -> dict:
    from hulc2_app.evaluate.paraphrases import read_paraphrases
    from hulc2_app.evaluate.tasks import evaluate_policy
    from hulc2_app.policy.agent import PolicyAgent
    from hulc2_app.policy.checkpoint import read_config
    from hulc2_app.policy.encoders import FeatureEncoders
    from hulc2_app.sim.env import PlayTableEnv
    from hulc2_app.tasks.catalog import TASKS

    unknown = [t for t in args.tasks or () if t not in TASKS]
    if unknown:
        raise UsageError(f"no task {', '.join(unknown)} in the catalog (`hulc2-app tasks` lists them)")
    paraphrases = read_paraphrases(args.paraphrases) if args.paraphrases else None
    encoders = FeatureEncoders.for_policy(read_config(args.checkpoint), args.checkpoint)
    # refuses a bad checkpoint before any rollout; its sentence encoder then serves every trial's agent
    language = PolicyAgent(args.checkpoint, encoders).language
    bar = None
    if not args.quiet:
        from tqdm import tqdm

        bar = tqdm(total=len(args.tasks or TASKS) * args.trials, unit="trial", file=sys.stderr)
    # a state policy looks at no image: its trials run on physics alone, without the offscreen renderer
    env = None if encoders is not None else PlayTableEnv(SimConfig(render=False))
    try:
        result = evaluate_policy(lambda env, seed: PolicyAgent(args.checkpoint, encoders, language, seed=seed),
                                 [TASKS[t] for t in args.tasks] if args.tasks else None, args.trials, args.seed,
                                 args.start, paraphrases,
                                 progress=None if bar is None else lambda _: bar.update(), env=env)
    finally:
        if bar is not None:
            bar.close()
        if env is not None:
            env.close()
    return {"checkpoint": args.checkpoint, **result}


def add_commands(add: AddCommand) -> None:
    """Register this group's commands and their arguments."""
    p = add("train", "pre-train the gripper camera's frozen encoder on play frames", _train_gripper,
            kind="gripper-encoder")
    p.add_argument("--recordings", default=FOLDERS.recordings)
    p.add_argument("--out", help="run folder (default: models/gripper-encoder-<time>)")
    add_arguments(p, GripperTrainConfig)
    p = add("train", "train the language-conditioned policy (HULC) from the recordings", _train, kind="policy")
    p.add_argument("--recordings", default=FOLDERS.recordings)
    p.add_argument("--models", default=FOLDERS.models, help="where runs and the default encoders are")
    p.add_argument("--out", help="run folder (default: models/policy-<time>)")
    p.add_argument("--static-encoder", help="affordance run whose encoder reads the static camera (default: "
                                            "the active one)")
    p.add_argument("--gripper-encoder", help="gripper-encoder run (default: the active one in --models)")
    add_arguments(p, PolicyTrainConfig, PolicyConfig)  # the settings' flags, defaults and help (policy/config.py)
    p = add("evaluate", f"a policy's rollouts on single tasks, the oracle asked every step, {MAX_STEPS} steps each",
            _evaluate, kind="policy")
    p.add_argument("--checkpoint", required=True, help="run folder from `train policy`")
    p.add_argument("--trials", type=int, default=10, help="seeded start states per task")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tasks", nargs="+", help="task names (default: the whole catalog)")
    p.add_argument("--paraphrases", help="JSON object: task name -> list of instructions (default: the "
                                         "catalog's held-out paraphrase)")
    p.add_argument("--start", choices=STARTS, default="home",
                   help="home: the catalog's start states; handover: the scripted approach first, then the policy")
