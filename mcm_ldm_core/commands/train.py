"""``mcm-ldm train vae|style|ldm|distill|classifier|baseline``: train one stage into a run folder (torch is
imported only when it runs).

Train the model's stages in order into the same ``--out``: ``vae``, ``style`` (independent of the VAE), then
``ldm`` (needs both). ``--tiny`` trains the ``tiny`` configuration on the first ``TINY_CLIPS`` training clips
(seconds). ``distill`` (configuration ``distill``) trains a one-pass guidance-distilled student of a finished model
(the teacher its configuration names) into its own ``--out``, which becomes a complete model folder; with
``--tiny`` it keeps the given configuration (whose teacher must be a model of that size). The evaluation stages
``classifier`` and ``baseline`` (docs/evaluation.md) train into their own run folder with the ``eval``
configuration; the classifiers see only the clips of the configured part (its labels are their classes); ``--tiny``
keeps the given configuration and the first ``TINY_CLIPS`` training clips.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..options import DEVICES
from ..training import TrainingError
from .errors import CommandError

STAGE_NAMES = ("vae", "style", "ldm", "distill", "classifier", "baseline")
EVAL_STAGE_NAMES = ("classifier", "baseline")  # trained with an evaluation configuration
# Stages whose batches include the data set's unlabelled motion clips (the VAE's windows, the denoiser's
# self-reconstruction rows); the others learn from labels.
MOTION_STAGES = ("vae", "ldm", "distill")
TINY_CLIPS = 24  # the first training clips: on the Bandai Namco data, two part-1 contents in all their styles
TINY_CONFIG = "tiny"
DISTILL_CONFIG = "distill"  # the distill stage's default configuration (a student of the shipped model)


def add_train_parser(subparsers: argparse._SubParsersAction) -> None:
    """Register ``train`` (handler: :func:`run_train`)."""
    train = subparsers.add_parser(
        "train", help="train one stage of the model (vae, style, then ldm; distill) or of the evaluation "
                      "(classifier, baseline)",
        description="Train one stage into a run folder (a model folder plus checkpoints and logs). "
                    "Order: vae, style, ldm (the ldm stage needs the other two in the same --out). "
                    "distill: a one-pass guidance-distilled student of a trained model (configuration: distill). "
                    "classifier and baseline train the evaluation networks (configuration: eval).",
    )  # fmt: skip
    train.add_argument("stage", choices=STAGE_NAMES, help="the stage to train")
    train.add_argument("--config", default=None,
                       help="configuration name (default, paper, tiny; distill; eval for classifier/baseline) or "
                            ".toml file (default: default; distill for distill; eval for the evaluation "
                            "stages)")  # fmt: skip
    train.add_argument("--data", type=Path, default=None, help="built data set folder (default: the user cache)")
    train.add_argument("--out", type=Path, required=True, help="run folder, e.g. runs/NAME")
    train.add_argument("--resume", action="store_true", help="continue the stage from its checkpoint in --out")
    train.add_argument("--seed", type=int, default=0, help="random seed (default 0; a resumed run keeps its own)")
    train.add_argument("--device", choices=DEVICES, default="auto", help="auto: cuda when available, else cpu")
    train.add_argument("--tiny", action="store_true",
                       help=f"the {TINY_CONFIG} configuration on the first {TINY_CLIPS} training clips (seconds)")
    train.add_argument("--max-minutes", type=float, default=None,
                       help="training time limit of the whole stage, across resumes (default: the config's)")
    train.add_argument("--max-steps", type=int, default=None, help="step limit of the stage (default: the config's)")
    train.add_argument("--init", type=Path, default=None, metavar="MODEL_DIR",
                       help="start the stage's network from the weights of this model (or run) folder: fine-tuning "
                            "(the shapes must match; not with --resume)")  # fmt: skip
    train.set_defaults(handler=run_train)


def run_train(args: argparse.Namespace) -> int:
    from ..config import ConfigError
    from ..data import DatasetError

    try:
        train(args.stage, config=args.config, data=args.data, out=args.out, resume=args.resume, seed=args.seed,
              device=args.device, tiny=args.tiny, max_minutes=args.max_minutes, max_steps=args.max_steps,
              init=args.init)  # fmt: skip
    except (TrainingError, DatasetError, ConfigError) as error:
        raise CommandError(str(error)) from None
    return 0


def init_weights(built: Any, folder: Path, stage: str) -> Path:
    """Load ``folder``'s weights of ``stage``'s exported network into it (the distill student: its
    ``ldm.safetensors``); returns the file. `TrainingError` when the file is missing or does not fit."""
    from safetensors.torch import load_file

    path = folder / ("ldm.safetensors" if stage == "distill" else f"{stage}.safetensors")
    if not path.is_file():
        raise TrainingError(f"--init {folder}: no {path.name} there")
    try:
        built.exported.load_state_dict(load_file(str(path), device=str(built.device)))
    except RuntimeError as error:
        first = str(error).strip().splitlines()[0]
        raise TrainingError(f"--init {path}: its weights do not fit this configuration ({first})") from None
    return path


def resolve_device(name: str) -> Any:
    """``auto`` -> cuda when available, else cpu; ``cuda`` without a GPU is a TrainingError."""
    import torch

    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        raise TrainingError("--device cuda: no CUDA GPU is available to torch")
    return torch.device(name)


def train(
    stage: str,
    *,
    out: Path,
    config: str | Path | None = None,
    data: Path | None = None,
    resume: bool = False,
    seed: int = 0,
    device: str = "auto",
    tiny: bool = False,
    max_minutes: float | None = None,
    max_steps: int | None = None,
    init: Path | None = None,
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Train one stage into the run folder ``out``; returns its run.json entry. ``init``: a model (or run) folder
    whose weights of this stage's network the training starts from (fine-tuning)."""
    from ..config import load_config
    from ..data import Dataset, default_dataset_dir
    from ..evaluation.config import load_eval_config
    from ..training.distributed import check_stage, from_environment
    from ..training.loop import RunFolder, RunInfo, seed_everything, train_stage
    from ..training.registry import build_stage
    from ..training.stages import check_inputs
    from ..windows import ClipWindows, Labels, group_key

    if stage not in STAGE_NAMES:
        raise TrainingError(f"unknown stage {stage!r}; known: {', '.join(STAGE_NAMES)}")
    if stage in EVAL_STAGE_NAMES:
        cfg = load_eval_config(config or "eval")
    elif stage == "distill":  # --tiny keeps the given configuration: its teacher must be a model of that size
        cfg = load_config(config or DISTILL_CONFIG)
    else:
        cfg = load_config(TINY_CONFIG if tiny else config or "default")
    run = RunFolder(Path(out))
    check_inputs(stage, run)
    dataset_dir = Path(data) if data is not None else default_dataset_dir()
    dataset = Dataset.load(dataset_dir)
    if dataset.skeleton != cfg.skeleton:
        raise TrainingError(
            f"the data set at {dataset_dir} was built with the {dataset.skeleton!r} skeleton, the configuration "
            f"{cfg.name!r} trains on {cfg.skeleton!r}: rebuild it with `mcm-ldm data build --skeleton {cfg.skeleton}`"
        )
    train_clips, val_clips = dataset.split("train"), dataset.split("val")
    if stage in MOTION_STAGES and not tiny:  # other rigs' unlabelled motion: for reconstruction, not for labels
        train_clips, val_clips = train_clips + dataset.motion_split("train"), val_clips + dataset.motion_split("val")
    if stage == "classifier" and cfg.classifier.part:
        part = cfg.classifier.part
        train_clips, val_clips = [c for c in train_clips if c.part == part], [c for c in val_clips if c.part == part]
    if tiny:
        train_clips = train_clips[:TINY_CLIPS]
        groups = {group_key(c) for c in train_clips}
        val_clips = [c for c in val_clips if group_key(c) in groups]
    if not train_clips:
        raise TrainingError(f"the data set at {dataset_dir} has no training clips")
    labels = Labels.of(train_clips + val_clips)
    train_windows = ClipWindows.from_dataset(dataset, train_clips, cfg.window, labels)
    if val_clips:
        validation_split, val_windows = "val", ClipWindows.from_dataset(dataset, val_clips, cfg.window, labels)
    else:
        log(f"{stage}: no validation clips; validating on the training clips")
        validation_split, val_windows = "train", train_windows
    train_cfg = getattr(cfg, f"train_{stage}")
    limits = {"max_minutes": max_minutes, "max_steps": max_steps}
    train_cfg = dataclasses.replace(train_cfg, **{k: v for k, v in limits.items() if v is not None})

    torch_device = resolve_device(device)
    ranks, torch_device = from_environment(torch_device)  # several processes under torchrun
    check_stage(stage, ranks)
    if not ranks.main:
        progress, log = False, lambda *_: None
    if ranks.main:
        run.prepare(cfg, dataset.normalizer)
    ranks.agree(False, torch_device)  # the run folder is prepared before any rank reads it
    info = RunInfo(cfg, seed, dataset_dir, len(train_clips), validation_split)
    seed_everything(seed)  # module initialisation is part of the seeded run
    built = build_stage(stage, cfg, train_windows, val_windows, dataset.normalizer, run, torch_device)
    if init is not None:
        if resume:
            raise TrainingError("--init starts a stage from other weights; --resume continues this run: pick one")
        log(f"{stage}: starting from {init_weights(built, Path(init), stage)}")
    return train_stage(built, train_cfg, run, info, resume=resume, progress=progress, log=log, ranks=ranks)
