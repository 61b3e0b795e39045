"""One evaluation run: every row (references, baseline, our model's settings, ablations) on the same pairs.

Every motion is scored the same way, as canonical SMPL-22 joints (first frame at the origin facing +Z, floor at
0; real clips are recovered from their features like the model's outputs): classifier labels and embedding,
foot-skate ratio, floor-contact share, FSF, and TSI against the content clip (only for contents up to
``TSI_MAX_SECONDS``).
Our model runs through the public pipeline (`StyleTransferSession`): one session per pair and model, its
conditions cached across that model's rows.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ..model_files import ModelFolder
from ..motion import FPS, joints_from_features
from ..options import STARTS, SamplingOptions
from ..pipeline import StyleTransferSession
from .clips import ClipSource, EvalClip
from .metrics import (
    accuracy,
    foot_contact_share,
    foot_skate_ratio,
    foot_sliding_factor,
    frechet_distance,
    trajectory_similarity_index,
)
from .networks_io import AdaINTransfer, MotionClassifiers
from .pairs import Pair

TSI_MAX_SECONDS = 10.0  # the bar's TSI is on clips up to 10 s
# The options reported per model row.
SAMPLING_KEYS = ("guidance", "steps", "strength", "detail", "trajectory", "foot_lock", "precision")
RowKind = Literal["real", "content", "style", "baseline", "model"]
KeptOutputs = dict[tuple[int, str], np.ndarray]  # (pair index, row name) -> output joints (T, 22, 3)


@dataclass(frozen=True)
class RowSpec:
    """One row of the report. ``model``: a key of the evaluation's models (``ours`` or an ablation's label).

    Model rows only: the sampling options that differ from the model's defaults (None: the model's default,
    `SamplingOptions.defaults`); the seed is the evaluation's, plus the pair's index."""

    name: str
    kind: RowKind
    group: str  # "reference", "baseline", "ours", "ablation"
    model: str | None = None
    guidance: float | None = None
    steps: int | None = None
    strength: float | None = None
    start: str | None = None
    detail: float | None = None
    trajectory: str | None = None
    foot_lock: bool | None = None
    precision: str | None = None  # "int8": the ONNX backend's int8 sampling graphs

    def options(self, defaults: SamplingOptions, seed: int) -> SamplingOptions:
        """This row's sampling options on top of a model's ``defaults``."""
        return defaults.replace(guidance=self.guidance, steps=self.steps, strength=self.strength, start=self.start,
                                detail=self.detail, trajectory=self.trajectory, foot_lock=self.foot_lock,
                                seed=seed)  # fmt: skip


def model_row(name: str, group: str, model: str, **changes: Any) -> RowSpec:
    """A row of ``model`` with the sampling options ``changes`` (field names of `RowSpec`)."""
    return RowSpec(name, "model", group, model, **changes)


REFERENCE_ROWS = (
    RowSpec("real (C, S) clips", "real", "reference"),
    RowSpec("content copy", "content", "reference"),
    RowSpec("style copy", "style", "reference"),
)
BASELINE_ROW = RowSpec("AdaIN baseline (Aberman et al. 2020)", "baseline", "baseline")
DEFAULT_ROW = "ours (the model's defaults)"  # the shipped defaults: the row the quality bar judges
STRENGTH_SWEEP = (0.5, 0.6, 0.7, 0.8, 0.9, 1.0)  # edit strengths scored to choose the default (`default_strength`)
STRENGTH_SRA_DROP = 0.03  # the default strength may lose at most this much SRA against strength 1 ...
STRENGTH_SRA_MIN = 0.85  # ... and must keep at least this SRA
DETAIL_SWEEP = (0.0, 0.5, 1.0)  # content detail shares scored to choose the default (`default_detail`)
DETAIL_SRA_DROP = 0.03  # the default detail may lose at most this much SRA against detail 0
OURS_ROWS = (
    model_row("ours g 1.0", "ours", "ours", guidance=1.0),
    model_row(DEFAULT_ROW, "ours", "ours"),
    model_row("ours g 4.0", "ours", "ours", guidance=4.0),
    *(model_row(f"ours strength {s:g}", "ours", "ours", strength=s) for s in STRENGTH_SWEEP),
    *(model_row(f"ours start {start}", "ours", "ours", start=start) for start in STARTS),
    *(model_row(f"ours detail {d:g}", "ours", "ours", detail=d) for d in DETAIL_SWEEP),
    model_row("ours trajectory model", "ours", "ours", trajectory="model"),
    model_row("ours trajectory free", "ours", "ours", trajectory="free"),
    model_row("ours no foot lock", "ours", "ours", foot_lock=False),
    model_row("ours 20 steps", "ours", "ours", steps=20),
    model_row("ours 6 steps (fast preview)", "ours", "ours", steps=6),
)
GUIDANCE_CURVE = ("ours g 1.0", DEFAULT_ROW, "ours g 4.0")  # the SRA/CRA trade-off plot
INT8_ROW = model_row("ours int8 (ONNX)", "ours", "ours", precision="int8")  # the shipped defaults at int8


def ablation_rows(labels: Sequence[str]) -> list[RowSpec]:
    """Ablation models run with the model's own root path as generated (the trajectory condition is what one of them
    lacks)."""
    return [model_row(f"{label} (trajectory free)", "ablation", label, trajectory="free") for label in labels]


def full_rows(ablations: Sequence[str], int8: bool = False) -> list[RowSpec]:
    """Every row; `INT8_ROW` with ``int8`` (our model has int8 graphs)."""
    return [*REFERENCE_ROWS, BASELINE_ROW, *OURS_ROWS, *([INT8_ROW] if int8 else []), *ablation_rows(ablations)]


def default_strength(rows: dict[str, dict[str, Any]]) -> float | None:
    """The lowest swept strength whose SRA is at least max(SRA at strength 1 - 3 points, 85 %): the default rule
    (edits keep the most of the content that still transfers the style); None before the sweep has run."""
    sra = {s: rows[f"ours strength {s:g}"]["sra"] for s in STRENGTH_SWEEP if f"ours strength {s:g}" in rows}
    if 1.0 not in sra:
        return None
    floor = max(sra[1.0] - STRENGTH_SRA_DROP, STRENGTH_SRA_MIN)
    passing = [s for s, value in sra.items() if value >= floor - 1e-9]
    return min(passing) if passing else 1.0


def default_detail(rows: dict[str, dict[str, Any]]) -> float | None:
    """The highest swept detail whose SRA is at least SRA at detail 0 minus `DETAIL_SRA_DROP`: the default rule
    (results keep the most of the content's own detail that costs little of the style); None before the sweep."""
    sra = {d: rows[f"ours detail {d:g}"]["sra"] for d in DETAIL_SWEEP if f"ours detail {d:g}" in rows}
    if 0.0 not in sra:
        return None
    return max(d for d, value in sra.items() if value >= sra[0.0] - DETAIL_SRA_DROP - 1e-9)


def quick_rows() -> list[RowSpec]:
    return [REFERENCE_ROWS[0], REFERENCE_ROWS[1], BASELINE_ROW, model_row(DEFAULT_ROW, "ours", "ours")]


@dataclass
class Sample:
    """One row's result on one pair."""

    content: str
    style: str
    embedding: np.ndarray
    skate: float
    contact: float
    fsf_cm: float
    tsi_m: float | None  # None: the content is longer than TSI_MAX_SECONDS
    seconds: float | None  # None for copies of real clips


@dataclass
class RowResult:
    spec: RowSpec
    samples: list[Sample] = field(default_factory=list)
    options: SamplingOptions | None = None  # what a model row ran with (its first pair's seed)

    def summary(self, pairs: Sequence[Pair], reference_embeddings: np.ndarray) -> dict[str, Any]:
        contents = np.array([p.target[0] for p in pairs])
        styles = np.array([p.target[1] for p in pairs])
        tsi = [s.tsi_m for s in self.samples if s.tsi_m is not None]
        seconds = [s.seconds for s in self.samples if s.seconds is not None]
        sampling = {} if self.options is None else {name: getattr(self.options, name) for name in SAMPLING_KEYS}
        return {
            **{k: v for k, v in asdict(self.spec).items() if v is not None},
            **sampling,
            "pairs": len(self.samples),
            "cra": accuracy(np.array([s.content for s in self.samples]), contents),
            "sra": accuracy(np.array([s.style for s in self.samples]), styles),
            "fmd": frechet_distance(np.stack([s.embedding for s in self.samples]), reference_embeddings),
            "foot_skate": float(np.mean([s.skate for s in self.samples])),
            "foot_contact": float(np.mean([s.contact for s in self.samples])),
            "fsf_cm_per_frame": float(np.mean([s.fsf_cm for s in self.samples])),
            "tsi_m": float(np.mean(tsi)) if tsi else None,
            "seconds_per_pair": float(np.mean(seconds)) if seconds else None,
        }


def canonical_joints(features: np.ndarray) -> np.ndarray:
    """Canonical features (R, 263) -> joints (R + 1, 22, 3), as the pipeline recovers them."""
    return joints_from_features(np.asarray(features, dtype=np.float32), with_final_frame=True)


class Evaluator:
    """Scores rows on pairs. ``models``: key -> model folder (``ours`` and each ablation's label); ``backend`` and
    ``device`` pick each model's backend as the pipeline does (``load_backend``); an int8 row runs on ONNX."""

    def __init__(self, clips: ClipSource, classifiers: MotionClassifiers, baseline: AdaINTransfer | None,
                 models: dict[str, Path | str | None], seed: int = 0, backend: str = "auto",
                 device: str = "auto"):  # fmt: skip
        self.clips, self.classifiers, self.baseline = clips, classifiers, baseline
        self.models, self.seed, self.backend, self.device = models, seed, backend, device
        self._sessions: dict[tuple[str, str], StyleTransferSession] = {}  # (model key, precision) -> session

    def session(self, model: str, precision: str = "float32") -> StyleTransferSession:
        """The session of a model of the evaluation (``ours`` or an ablation's label), created once."""
        return self._session((model, precision))

    def _session(self, key: tuple[str, str]) -> StyleTransferSession:
        if key not in self._sessions:
            model, precision = key
            folder = ModelFolder.load(self.models[model])
            backend, device = (self.backend, self.device) if precision == "float32" else ("onnx", "cpu")
            options = SamplingOptions.defaults(folder.config, backend=backend, device=device, precision=precision)
            self._sessions[key] = StyleTransferSession(folder, options=options)
        return self._sessions[key]

    def backends(self) -> dict[str, str]:
        """The backend each model ran on so far (its ``name``; models at int8 are keyed ``<model> int8``)."""
        return {model if precision == "float32" else f"{model} {precision}": session.backend.name
                for (model, precision), session in self._sessions.items()}  # fmt: skip

    def score(self, joints_m: np.ndarray, content_joints_m: np.ndarray, seconds: float | None) -> Sample:
        label = self.classifiers.classify(joints_m)
        short = len(content_joints_m) <= TSI_MAX_SECONDS * FPS
        tsi = trajectory_similarity_index(joints_m, content_joints_m) if short else None
        return Sample(label.content, label.style, label.embedding, foot_skate_ratio(joints_m),
                      foot_contact_share(joints_m), foot_sliding_factor(joints_m), tsi, seconds)  # fmt: skip

    def embed(self, clips: Sequence[EvalClip]) -> np.ndarray:
        """FMD embeddings (N, 2E) of real clips."""
        return np.stack([self.classifiers.classify(canonical_joints(self.clips.features(c))).embedding for c in clips])

    def classifier_accuracy(self, clips: Sequence[EvalClip]) -> dict[str, float]:
        """Top-1 accuracy of both classifiers on real clips (the ceiling of CRA / SRA)."""
        labels = [self.classifiers.classify(canonical_joints(self.clips.features(c))) for c in clips]
        return {"clips": len(clips),
                "content": accuracy(np.array([x.content for x in labels]), np.array([c.content for c in clips])),
                "style": accuracy(np.array([x.style for x in labels]), np.array([c.style for c in clips]))}  # fmt: skip

    def run(self, rows: Sequence[RowSpec], pairs: Sequence[Pair], progress: Callable[[int, int], None] | None = None,
            keep: Callable[[Pair, RowSpec], bool] | None = None) -> tuple[list[RowResult], KeptOutputs]:  # fmt: skip
        """Every row on every pair; also the output joints of the (pair, row) combinations ``keep`` selects (for
        previews), keyed by (pair index, row name)."""
        results = [RowResult(spec) for spec in rows]
        kept: KeptOutputs = {}
        for done, pair in enumerate(pairs):
            content = self.clips.features(pair.content)
            style = self.clips.features(pair.style)
            content_joints = canonical_joints(content)
            prepared: dict[tuple[str, str], float] = {}
            for result in results:
                joints, seconds = self._output(result, pair, content, style, prepared)
                result.samples.append(self.score(joints, content_joints, seconds))
                if keep is not None and keep(pair, result.spec):
                    kept[(pair.index, result.spec.name)] = joints
            if progress is not None:
                progress(done + 1, len(pairs))
        return results, kept

    def _output(self, row: RowResult, pair: Pair, content: np.ndarray, style: np.ndarray,
                prepared: dict[tuple[str, str], float]) -> tuple[np.ndarray, float | None]:  # fmt: skip
        """The row's output joints for one pair and the seconds it took (None for copies)."""
        spec = row.spec
        if spec.kind == "real":
            return canonical_joints(self.clips.features(pair.reference)), None
        if spec.kind == "content":
            return canonical_joints(content), None
        if spec.kind == "style":
            return canonical_joints(style), None
        begin = time.perf_counter()
        if spec.kind == "baseline":
            if self.baseline is None:
                raise ValueError("the baseline row needs the baseline network")
            joints = self.baseline.transfer(content, style)
            return joints, time.perf_counter() - begin
        assert spec.model is not None
        key = (spec.model, spec.precision or "float32")
        session = self._session(key)
        if key not in prepared:  # one prepare per pair and session; every row of the session pays for it
            session.prepare(content, style)
            prepared[key] = time.perf_counter() - begin
            begin = time.perf_counter()
        options = spec.options(session.options, self.seed + pair.index)
        if row.options is None:
            row.options = options
        # Every row samples (its time is a whole transfer's; the content's detail, decoded once, is cached).
        result = session.run(options, reuse_latents=False)
        return result.joints, prepared[key] + time.perf_counter() - begin
