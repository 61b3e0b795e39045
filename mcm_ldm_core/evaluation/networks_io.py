"""The evaluation networks folder (``mcm_ldm_core/models/eval/`` or a run folder ``runs/eval-v1/``): loading the
classifiers and the baseline for inference, and packing a run folder into the small shipped folder.

===========================  ========================================================================
``config.toml``              the :class:`~mcm_ldm_core.evaluation.config.EvalConfig`
``stats.npz``                the data set's feature normaliser (both networks read normalised features)
``classifier_labels.json``   ``{"contents": [...], "styles": [...]}``: the classes, in logit order
``classifier.safetensors``   the content and style classifiers (``content.*``, ``style.*``)
``baseline.safetensors``     the AdaIN baseline's generator (its discriminator is training state only)
===========================  ========================================================================
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file

from ..files import write_atomically
from ..model_files import MODELS_DIR, STATS_FILE, verify_model_folder, write_manifest
from ..motion import Normalizer, features_from_joints, joints_from_features
from ..pipeline import KEEP_TRAJECTORY_DIMS, blend_windows, crop_windows, window_starts
from ..windows import crop, tile_starts
from .config import EvalConfig, eval_config_from_dict
from .networks import CLASSIFIER_DIMS, AdaINBaseline, Classifiers

EVAL_MODEL_DIR = MODELS_DIR / "eval"
CONFIG_FILE = "config.toml"
LABELS_FILE = "classifier_labels.json"
CLASSIFIER_FILE = "classifier.safetensors"
BASELINE_FILE = "baseline.safetensors"
PACKED_FILES = (CONFIG_FILE, STATS_FILE, LABELS_FILE, CLASSIFIER_FILE, BASELINE_FILE)


class EvalModelError(FileNotFoundError):
    """The evaluation networks folder is missing or incomplete (the message names the file)."""


def _need(path: Path) -> Path:
    if not path.is_file():
        raise EvalModelError(f"{path}: missing (train it with `mcm-ldm train classifier|baseline --out DIR`)")
    return path


def read_eval_config(folder: Path) -> EvalConfig:
    path = _need(folder / CONFIG_FILE)
    return eval_config_from_dict(tomllib.loads(path.read_text()), str(path))


@dataclass
class Classification:
    """A clip's predicted labels and its FMD embedding (content ⊕ style classifier embeddings, (2E,))."""

    content: str
    style: str
    embedding: np.ndarray


class MotionClassifiers:
    """The content and style classifiers on canonical joints: clip logits = mean over the clip's tiling windows."""

    def __init__(self, folder: Path = EVAL_MODEL_DIR):
        folder = Path(folder)
        verify_model_folder(folder)
        self.config = read_eval_config(folder)
        self.normalizer = Normalizer.load(_need(folder / STATS_FILE))
        labels = json.loads(_need(folder / LABELS_FILE).read_text())
        self.contents, self.styles = tuple(labels["contents"]), tuple(labels["styles"])
        self.networks = Classifiers(self.config.classifier, len(self.contents), len(self.styles))
        state = load_file(str(_need(folder / CLASSIFIER_FILE)))
        self.networks.load_state_dict({k: v.float() for k, v in state.items()})
        self.networks.eval()

    def classify_features(self, features: np.ndarray) -> Classification:
        """Canonical features (R, 263) -> labels and embedding."""
        rows = self.normalizer.normalize(np.asarray(features, dtype=np.float32))
        window = self.config.window
        tiles = np.stack([crop(rows, s, window) for s in tile_starts(len(rows), window)])[..., CLASSIFIER_DIMS]
        x = torch.from_numpy(np.ascontiguousarray(tiles, dtype=np.float32))
        with torch.inference_mode():
            parts = []
            for net in (self.networks.content, self.networks.style):
                embedding = net.embed(x)
                parts.append((net.head(embedding).mean(dim=0).numpy(), embedding.mean(dim=0).numpy()))
        (content_logits, content_emb), (style_logits, style_emb) = parts
        return Classification(self.contents[int(content_logits.argmax())], self.styles[int(style_logits.argmax())],
                              np.concatenate([content_emb, style_emb]).astype(np.float64))  # fmt: skip

    def classify(self, joints_m: np.ndarray) -> Classification:
        """SMPL-22 joints (T, 22, 3) m at 20 fps (any placement) -> labels and embedding."""
        return self.classify_features(features_from_joints(joints_m))


class AdaINTransfer:
    """The AdaIN baseline on whole clips: the content is cut into the model's overlapping windows, each decoded with
    the style code (the mean over the style clip's windows) and cross-faded back (the pipeline's blending); the
    root trajectory is kept from the content as the pipeline's ``trajectory="keep"``. No foot lock."""

    def __init__(self, folder: Path = EVAL_MODEL_DIR):
        folder = Path(folder)
        verify_model_folder(folder)
        self.config = read_eval_config(folder)
        self.normalizer = Normalizer.load(_need(folder / STATS_FILE))
        self.network = AdaINBaseline(self.config.baseline, self.config.window)
        state = load_file(str(_need(folder / BASELINE_FILE)))
        self.network.load_state_dict({k: v.float() for k, v in state.items()})
        self.network.eval()

    def _windows(self, features: np.ndarray) -> tuple[torch.Tensor, list[int]]:
        rows = self.normalizer.normalize(np.asarray(features, dtype=np.float32))
        starts = window_starts(len(rows), self.config.window)
        return torch.from_numpy(crop_windows(rows, starts, self.config.window).astype(np.float32)), starts

    def transfer(self, content: np.ndarray, style: np.ndarray) -> np.ndarray:
        """Canonical content and style features (R, 263), (R', 263) -> output joints (R + 1, 22, 3), canonical."""
        content_windows, starts = self._windows(content)
        style_windows, _ = self._windows(style)
        with torch.inference_mode():
            code = self.network.style_coder(style_windows).mean(dim=0, keepdim=True)  # (1, S)
            out = self.network.transfer(content_windows, code.expand(len(content_windows), -1)).numpy()
        features = self.normalizer.denormalize(blend_windows(out, starts, len(content)))
        features[:, KEEP_TRAJECTORY_DIMS] = content[:, KEEP_TRAJECTORY_DIMS]
        return joints_from_features(features.astype(np.float32), with_final_frame=True)


def pack_eval_folder(source: Path, target: Path = EVAL_MODEL_DIR) -> list[Path]:
    """Copy a run folder's evaluation networks (no checkpoints or logs) into ``target``, weights as float16."""
    from safetensors.numpy import load_file as load_numpy
    from safetensors.numpy import save_file

    source, target = Path(source), Path(target)
    for name in PACKED_FILES:
        _need(source / name)
    target.mkdir(parents=True, exist_ok=True)
    written = []
    for name in PACKED_FILES:
        out = target / name
        if name.endswith(".safetensors"):
            tensors = {k: v.astype(np.float16) if v.dtype == np.float32 else v
                       for k, v in load_numpy(str(source / name)).items()}  # fmt: skip
            write_atomically(out, lambda tmp, tensors=tensors: save_file(tensors, str(tmp)))
        else:
            write_atomically(out, lambda tmp, name=name: tmp.write_bytes((source / name).read_bytes()))
        written.append(out)
    written.append(write_manifest(target))
    return written
