"""SamplingOptions: one source for the defaults and ranges of every entry point, and one-line refusals."""

from __future__ import annotations

import argparse
import math
import os
import re
from dataclasses import replace
from pathlib import Path

import pytest

from mcm_ldm_core.commands.bench import add_bench_parser
from mcm_ldm_core.commands.cli import build_parser
from mcm_ldm_core.commands.errors import CommandError
from mcm_ldm_core.commands.transfer import sampling_options
from mcm_ldm_core.config import ModelConfig, load_config
from mcm_ldm_core.evaluation.evaluator import DEFAULT_ROW, OURS_ROWS
from mcm_ldm_core.model_files import ModelFolder
from mcm_ldm_core.options import GUIDANCE_LIMITS, OptionsError, SamplingOptions, sampling_ranges, steps_to_run

REPO = Path(__file__).resolve().parents[2]


def shipped() -> ModelFolder:
    return ModelFolder.load(None)


def test_defaults_are_the_model_configuration() -> None:
    config = shipped().config
    options = SamplingOptions.defaults(config)
    assert (options.guidance, options.steps, options.strength, options.start, options.detail) == (
        config.diffusion.guidance, config.diffusion.sample_steps, config.diffusion.strength,
        config.diffusion.start, config.diffusion.detail)  # fmt: skip
    assert options.validate(config) is options
    other = replace(config, diffusion=replace(config.diffusion, guidance=3.0, sample_steps=30, strength=0.7,
                                              start="noise", detail=0.25))  # fmt: skip
    assert SamplingOptions.defaults(other).replace(seed=4) == SamplingOptions(3.0, 30, 0.7, "noise", 0.25, seed=4)
    assert ModelConfig().diffusion.detail == 0.0  # a model folder from before the option decodes as it did


@pytest.mark.parametrize("command", ["transfer", "demo"])
def test_command_line_defaults_are_the_models(command: str) -> None:
    model = shipped()
    argv = [command, "--content", "c.bvh", "--style", "s.bvh", "-o", "o.bvh"] if command == "transfer" else [command]
    args = build_parser().parse_args(argv)
    assert sampling_options(args, model) == SamplingOptions.defaults(model.config)
    other = replace(model, config=replace(model.config, diffusion=replace(model.config.diffusion, guidance=1.5)))
    assert sampling_options(args, other).guidance == 1.5  # read from the model, not written in the parser
    starts = replace(model, config=replace(model.config, diffusion=replace(model.config.diffusion, start="noise")))
    assert sampling_options(args, starts).start == "noise"
    assert sampling_options(build_parser().parse_args([*argv, "--start", "noise"]), model).start == "noise"
    assert sampling_options(build_parser().parse_args([*argv, "--detail", "0.25"]), model).detail == 0.25


def test_evaluator_and_bench_defaults_are_the_models() -> None:
    model = shipped()
    defaults = SamplingOptions.defaults(model.config)
    row = next(r for r in OURS_ROWS if r.name == DEFAULT_ROW)
    assert row.options(defaults, seed=0) == defaults
    parser = argparse.ArgumentParser()
    add_bench_parser(parser.add_subparsers())
    assert not any(a.dest in ("guidance", "steps", "strength") for a in parser._actions)  # the bench asks the model


def test_no_entry_point_writes_the_literal_defaults() -> None:
    config = ModelConfig()
    literal = re.compile(
        rf"(guidance|default)\s*[:=]\s*{re.escape(repr(config.diffusion.guidance))}\b"
        rf"|steps\s*[:=]\s*{config.diffusion.sample_steps}\b"
    )
    offenders = []
    for folder in ("mcm_ldm_core", "addon", "scripts"):
        for path in (REPO / folder).rglob("*.py"):
            if path.name == "config.py":  # the configuration's own dataclass defaults
                continue
            for number, line in enumerate(path.read_text().splitlines(), start=1):
                if literal.search(line):
                    offenders.append(f"{path.relative_to(REPO)}:{number}: {line.strip()}")
    assert not offenders, offenders


def test_ranges_come_from_the_model() -> None:
    student = shipped().config
    assert student.denoiser.guidance_input
    assert sampling_ranges(student).guidance == (0.0, student.distill.guidance_max)
    teacher = load_config("default")
    assert sampling_ranges(teacher).guidance == GUIDANCE_LIMITS
    assert sampling_ranges(teacher).steps == (1, teacher.diffusion.train_steps)
    assert sampling_ranges(teacher).threads == (1, os.cpu_count())


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"guidance": -5.0}, r"^guidance must be 0 to 6 for this model \(the range it was distilled on\), got -5.0$"),
        ({"guidance": 7.0}, "guidance must be 0 to 6"),
        ({"guidance": math.nan}, "guidance must be"),
        ({"steps": 0}, "steps must be 1 to 1000"),
        ({"steps": 2.5}, "steps must be"),
        ({"strength": 0.0}, "strength must be above 0 and at most 1"),
        ({"strength": 1.5}, "strength must be above 0"),
        ({"strength": 0.01, "steps": 20}, "runs no step"),
        ({"detail": -0.1}, "^detail must be 0 to 1, got -0.1$"),
        ({"detail": 1.5}, "detail must be 0 to 1"),
        ({"detail": math.nan}, "detail must be 0 to 1"),
        ({"seed": -1}, "seed must be"),
        ({"trajectory": "straight"}, "trajectory must be one of keep, model"),
        ({"start": "random"}, "^start must be one of noise, inversion, got 'random'$"),
        ({"backend": "tpu"}, "backend must be one of"),
        ({"precision": "int4"}, "precision must be one of"),
        ({"threads": 0}, "threads must be 1 to"),
        ({"threads": (os.cpu_count() or 1) + 1}, "threads must be 1 to"),
    ],
)
def test_out_of_range_options_are_one_line_errors(changes: dict, message: str) -> None:
    config = shipped().config
    with pytest.raises(OptionsError, match=message) as caught:
        SamplingOptions.defaults(config).replace(**changes).validate(config)
    assert "\n" not in str(caught.value)


def test_unknown_option_names_are_refused() -> None:
    with pytest.raises(OptionsError, match="unknown sampling option"):
        SamplingOptions.defaults(ModelConfig()).replace(guidence=2.0)


def test_steps_to_run_rounds_the_strength() -> None:
    assert [steps_to_run(50, s) for s in (1.0, 0.8, 0.5, 0.01)] == [50, 40, 25, 0]


def test_the_command_line_says_which_flag_is_out_of_range() -> None:
    args = build_parser().parse_args(["transfer", "--content", "c.bvh", "--style", "s.bvh", "-o", "o.bvh",
                                      "--guidance", "-5"])  # fmt: skip
    with pytest.raises(CommandError, match=r"^--guidance must be 0 to 6"):
        sampling_options(args, shipped())
    args = build_parser().parse_args(["transfer", "--content", "c.bvh", "--style", "s.bvh", "-o", "o.bvh",
                                      "--strength", "0"])  # fmt: skip
    with pytest.raises(CommandError, match=r"^--strength must be above 0"):
        sampling_options(args, shipped())
