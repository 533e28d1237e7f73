"""One config source: the config dataclasses check themselves, and the command line's flags and the Train
tab's form are made from the same fields (no viser, no training)."""

import json
import math
from pathlib import Path

import pytest

from hulc2_app.affordance.config import AffordanceConfig, TrainConfig, decoder_channels_for, training_config
from hulc2_app.errors import Hulc2Error
from hulc2_app.model_kinds import MODEL_KINDS
from hulc2_app.training.settings import ConfigError
from hulc2_app.ui.train_job import TrainOptions

DEMO = Path(__file__).resolve().parents[1] / "models" / "demo-affordance"


def _train_parser():
    """The argument parser of `hulc2-app train affordance`, as the command line builds it."""
    from hulc2_app.cli import _parser

    train = _parser()[0]._subparsers._group_actions[0].choices["train"]
    return train._subparsers._group_actions[0].choices["affordance"]


def test_the_decoder_follows_the_width():
    from hulc2_app.affordance.model import AffordanceNet

    assert AffordanceConfig(width=32).decoder_channels == (256, 128, 64, 32, 16)
    assert AffordanceConfig().decoder_channels == decoder_channels_for(16) == (128, 64, 32, 16, 8)
    model = AffordanceNet(AffordanceConfig(image_size=64, width=32))
    assert [block.convs[0].out_channels for block in model.up] == [256, 128, 64, 32, 16]
    assert AffordanceConfig(width=8, decoder_channels=[64, 32, 16, 8, 4]).decoder_channels == (64, 32, 16, 8, 4), \
        "a run's saved channels (a JSON list) are kept, as a tuple"


@pytest.mark.parametrize("build, message", [
    (lambda: TrainConfig(data_fraction=0.0), r"data fraction must be a finite number in \(0, 1\], not 0.0"),
    (lambda: TrainConfig(data_fraction=1.5), "data fraction must be"),
    (lambda: TrainConfig(epochs=0), "epochs must be a whole number at least 1"),
    (lambda: TrainConfig(epochs=2.5), "epochs must be a whole number"),
    (lambda: TrainConfig(minutes=-1.0), "minutes must be a finite number above 0"),
    (lambda: TrainConfig(minutes=math.nan), "minutes must be"),
    (lambda: TrainConfig(val_fraction=1.0), r"val fraction must be a finite number in \(0, 1\)"),
    (lambda: TrainConfig(counterfactual_weight=math.inf), "counterfactual weight must be a finite number at least 0"),
    (lambda: TrainConfig(colour_swap=1.5), r"colour swap must be a finite number in \[0, 1\]"),
    (lambda: TrainConfig(batch_size=0), "batch size must be a whole number at least 1"),
    (lambda: TrainConfig(seed=-1), "seed must be"),
    (lambda: TrainConfig(device="tpu"), "device must be one of auto, cpu, cuda"),
    (lambda: AffordanceConfig(image_size=100), "image size must be a multiple of 32 in 32..512, not 100"),
    (lambda: AffordanceConfig(width=2), "width must be a whole number in 4..128"),
    (lambda: AffordanceConfig(depth_head="sonar"), "depth head must be one of pixel, pixel-language, reference"),
    (lambda: AffordanceConfig(decoder_channels=(8, 8)), "decoder channels must be 5 positive whole numbers"),
    (lambda: training_config({"sizes": 64}), "no such setting: sizes"),
])
def test_a_value_out_of_range_is_refused_when_the_config_is_built(build, message):
    with pytest.raises(ConfigError, match=message) as refused:
        build()
    assert isinstance(refused.value, Hulc2Error) and isinstance(refused.value, ValueError)
    assert "--" not in str(refused.value), "library messages do not quote command-line flags"


def test_the_command_line_and_the_form_expose_the_same_settings_with_the_same_defaults():
    parser = _train_parser()
    cli = {a.dest: a.default for a in parser._actions if a.option_strings and a.dest not in ("help", "json", "quiet")}
    form = {item.name: item for item in MODEL_KINDS["affordance"].form()}
    assert {"data_fraction", "val_fraction", "epochs", "minutes", "image_size", "width"} == set(form)
    assert set(form) <= set(cli), "every form field is a flag of `train affordance`"
    train, model = TrainConfig(), AffordanceConfig()
    for name, item in form.items():
        default = getattr(train if hasattr(train, name) else model, name)
        if name == "minutes":  # the one declared difference: the form starts at a 30-minute budget
            assert cli[name] is default is None and item.initial == 30.0 and item.parse(0.0) is None
            continue
        assert item.parse(item.initial) == cli[name] == default, name
    defaults = training_config({})
    assert defaults == TrainConfig() and defaults.model == AffordanceConfig()


def test_the_job_runner_passes_the_settings_as_the_command_line_reads_them():
    from hulc2_app.training.settings import values_from

    settings = {"data_fraction": 0.25, "epochs": 3, "minutes": 1.5, "image_size": 64, "width": 8,
                "val_fraction": 0.45, "colour_swap": 0.0, "depth_head": "reference", "device": "cpu"}
    argv = TrainOptions("recs", "models/x", settings=settings).argv()
    assert argv[argv.index("train"):argv.index("train") + 3] == ["train", "affordance", "--json"]
    args = _train_parser().parse_args(argv[argv.index("affordance") + 1:])
    assert values_from(args, TrainConfig, AffordanceConfig) == {**values_from(_train_parser().parse_args(
        []), TrainConfig, AffordanceConfig), **settings}
    with pytest.raises(ConfigError, match="width must be"):
        TrainOptions("recs", "models/x", settings={"width": 1000})
    policy = TrainOptions("recs", "models/p", kind="policy", settings={"obs": "state", "minutes": 5.0}).argv()
    assert policy[policy.index("train"):policy.index("train") + 3] == ["train", "policy", "--json"]
    assert policy[policy.index("--obs") + 1] == "state" and policy[policy.index("--minutes") + 1] == "5.0"
    with pytest.raises(ConfigError, match="lr must be"):
        TrainOptions("recs", "models/p", kind="policy", settings={"lr": float("nan")})
    with pytest.raises(ConfigError, match="no model kind"):
        TrainOptions("recs", "models/x", kind="planner")
    # the gripper-camera encoder is a model kind like the others: its command, its form, its flags
    gripper = MODEL_KINDS["gripper_encoder"]
    assert {item.name for item in gripper.form()} == {"minutes", "steps", "val_fraction"}
    argv = TrainOptions("recs", "models/g", kind="gripper_encoder", settings={"steps": 200, "minutes": 2.0}).argv()
    assert argv[argv.index("train"):argv.index("train") + 3] == ["train", "gripper-encoder", "--json"]
    assert argv[argv.index("--steps") + 1] == "200" and argv[argv.index("--minutes") + 1] == "2.0"
    with pytest.raises(ConfigError, match="steps must be"):
        TrainOptions("recs", "models/g", kind="gripper_encoder", settings={"steps": 0})


def test_the_command_line_refuses_a_bad_setting_in_one_line(tmp_path, capsys):
    from hulc2_app.cli import main

    assert main(["train", "affordance", "--recordings", str(tmp_path), "--data-fraction", "2"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["hulc2-app train affordance: --data-fraction: data fraction must be a finite number in (0, 1], not 2.0"]


def test_existing_checkpoints_still_describe_their_model():
    saved = json.loads((DEMO / "config.json").read_text())
    config = AffordanceConfig(**saved["model"])
    assert config == AffordanceConfig(), "the demo checkpoint is today's default model"
    assert TrainConfig(**{**saved["train"], "model": config}).epochs == saved["train"]["epochs"]
