"""The two evaluation stages (docs/evaluation.md), trained by the same loop as the model's stages.

``classifier``
    The content and the style classifier (:class:`~mcm_ldm_core.evaluation.networks.Classifiers`), trained
    together on random windows of balanced training clips: the sum of both cross-entropies. Validation: the same
    loss over the windows tiling every validation clip, and each classifier's clip-level top-1 accuracy (logits
    averaged over a clip's windows), the ceiling of CRA / SRA. At the end: ``classifier_labels.json``.
``baseline``
    The 1D-conv + AdaIN baseline in the manner of Aberman et al. 2020, unpaired: a content window ``a`` and a style
    window ``b`` of any two balanced training clips. Generator loss: L1 self-reconstruction D(Ec(a), Es(a)) = a,
    ``cycle_weight`` x L1 cycle reconstruction D(Ec(D(Ec(a), Es(b))), Es(a)) = a, ``triplet_weight`` x a batch-hard
    triplet loss on the unit style codes (same style closer than other styles by ``triplet_margin``), and
    ``adversarial_weight`` x LSGAN against a discriminator with one head per style (the transfer judged by the head
    of ``b``'s style). The discriminator's own LSGAN loss is added (its gradients only reach the discriminator, the
    generator's adversarial term only reaches the generator), so one optimiser steps both. Validation (selects the
    weights): self-reconstruction + cycle loss on fixed validation windows.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.func import functional_call

from ..evaluation.config import EvalConfig
from ..evaluation.networks import CLASSIFIER_DIMS, AdaINBaseline, Classifiers, StyleDiscriminator
from ..files import write_atomically
from ..windows import ClipWindows
from .loop import RunFolder, Stage, Validation
from .tensors import VALIDATION_SEED, all_tiles, chunks, tensor

CLASSIFIER_LABELS_FILE = "classifier_labels.json"
BASELINE_VAL_BATCHES = 4


class ClassifierStage(Stage):
    name = "classifier"

    def __init__(self, cfg: EvalConfig, train: ClipWindows, val: ClipWindows, device: torch.device):
        self.train, self.val, self.device = train, val, device
        self.batch_size = cfg.train_classifier.batch_size
        labels = train.labels
        self.networks = Classifiers(cfg.classifier, len(labels.contents), len(labels.styles)).to(device)
        windows, owner = all_tiles(val)
        self.val_windows, self.val_owner = windows[..., CLASSIFIER_DIMS], owner

    @property
    def trainable(self) -> nn.Module:
        return self.networks

    @property
    def exported(self) -> nn.Module:
        return self.networks

    def loss(self, rng: np.random.Generator, generator: torch.Generator) -> tuple[Tensor, dict[str, float]]:
        clips = self.train.balanced_clips(rng, self.batch_size)
        x = tensor(self.train.random_windows(clips, rng)[self.rows][..., CLASSIFIER_DIMS], self.device)
        clips = clips[self.rows]
        content = F.cross_entropy(self.networks.content(x), torch.from_numpy(self.train.content_ids[clips]))
        style = F.cross_entropy(self.networks.style(x), torch.from_numpy(self.train.style_ids[clips]))
        return content + style, {"content_ce": float(content.detach()), "style_ce": float(style.detach())}

    def validate(self) -> Validation:
        figures: dict[str, float] = {}
        total = 0.0
        for kind in ("content", "style"):
            net = getattr(self.networks, kind)
            logits = np.concatenate([net(tensor(self.val_windows[p], self.device)).cpu().numpy()
                                     for p in chunks(len(self.val_windows))])  # fmt: skip
            ids = getattr(self.val, f"{kind}_ids")
            window_ce = float(F.cross_entropy(torch.from_numpy(logits), torch.from_numpy(ids[self.val_owner])))
            clip_logits = np.zeros((len(self.val), logits.shape[1]))
            np.add.at(clip_logits, self.val_owner, logits)
            figures[f"{kind}_ce"] = round(window_ce, 6)
            figures[f"{kind}_accuracy"] = round(float(np.mean(clip_logits.argmax(axis=1) == ids)), 4)
            total += window_ce
        return Validation(total, figures)

    def finish(self, run: RunFolder) -> dict[str, Any]:
        labels = {"contents": list(self.train.labels.contents), "styles": list(self.train.labels.styles)}
        write_atomically(run.path / CLASSIFIER_LABELS_FILE, lambda tmp: tmp.write_text(json.dumps(labels, indent=1)))
        return {"labels": labels}


def batch_hard_triplet(codes: Tensor, labels: Tensor, margin: float) -> Tensor:
    """Batch-hard triplet loss (Hermans et al. 2017) on unit codes (B, S) with labels (B,); anchors lacking a
    positive or a negative are left out (0 when none is left)."""
    dist = torch.cdist(codes, codes)  # (B, B)
    same = labels[:, None] == labels[None, :]
    eye = torch.eye(len(labels), dtype=torch.bool, device=codes.device)
    positives, negatives = same & ~eye, ~same
    valid = positives.any(dim=1) & negatives.any(dim=1)
    if not bool(valid.any()):
        return codes.sum() * 0.0
    hardest_positive = dist.masked_fill(~positives, float("-inf")).amax(dim=1)
    hardest_negative = dist.masked_fill(~negatives, float("inf")).amin(dim=1)
    return F.relu(hardest_positive - hardest_negative + margin)[valid].mean()


class BaselineStage(Stage):
    name = "baseline"

    def __init__(self, cfg: EvalConfig, train: ClipWindows, val: ClipWindows, device: torch.device):
        self.cfg, self.train, self.device = cfg.baseline, train, device
        self.batch_size = cfg.train_baseline.batch_size
        self.generator = AdaINBaseline(cfg.baseline, cfg.window)
        self.discriminator = StyleDiscriminator(cfg.baseline, len(train.labels.styles))
        self.networks = nn.ModuleDict({"generator": self.generator, "discriminator": self.discriminator}).to(device)
        rng = np.random.default_rng(VALIDATION_SEED)
        self.val_batches = [self._windows(val, rng) for _ in range(BASELINE_VAL_BATCHES)]

    @property
    def trainable(self) -> nn.Module:
        return self.networks

    @property
    def exported(self) -> nn.Module:
        return self.generator

    def _windows(self, windows: ClipWindows, rng: np.random.Generator) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """Content windows a, style windows b (B, W, F) and their style ids (B,)."""
        a_clips, b_clips = windows.balanced_clips(rng, self.batch_size), windows.balanced_clips(rng, self.batch_size)
        a, b = (tensor(windows.random_windows(c, rng), self.device) for c in (a_clips, b_clips))
        ids = (torch.from_numpy(windows.style_ids[c]).to(self.device) for c in (a_clips, b_clips))
        return a, b, *ids

    def _reconstructions(self, a: Tensor, b: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """Self-reconstruction L1, cycle L1, the transfers y (B, W, F), style codes of a and b (B, S)."""
        net = self.generator
        content_a, style_a, style_b = net.content_encoder(a), net.style_coder(a), net.style_coder(b)
        rec = F.l1_loss(net.decoder(content_a, style_a), a)
        y = net.decoder(content_a, style_b)
        cycle = F.l1_loss(net.decoder(net.content_encoder(y), style_a), a)
        return rec, cycle, y, style_a, style_b

    def loss(self, rng: np.random.Generator, generator: torch.Generator) -> tuple[Tensor, dict[str, float]]:
        a, b, ids_a, ids_b = self._windows(self.train, rng)
        rec, cycle, y, style_a, style_b = self._reconstructions(a, b)
        codes = F.normalize(torch.cat([style_a, style_b]), dim=1)
        triplet = batch_hard_triplet(codes, torch.cat([ids_a, ids_b]), self.cfg.triplet_margin)
        rows = torch.arange(len(a), device=self.device)
        disc = self.discriminator
        frozen = {k: v.detach() for k, v in disc.named_parameters()}
        adversarial = (functional_call(disc, frozen, (y,))[rows, ids_b] - 1.0).pow(2).mean()  # generator's term
        real = disc(a)[rows, ids_a]
        fake = disc(y.detach())[rows, ids_b]
        disc_loss = (real - 1.0).pow(2).mean() + fake.pow(2).mean()  # the discriminator's own
        c = self.cfg
        generator_loss = rec + c.cycle_weight * cycle + c.triplet_weight * triplet + c.adversarial_weight * adversarial
        parts = {"rec": rec, "cycle": cycle, "triplet": triplet, "adversarial": adversarial, "disc": disc_loss}
        return generator_loss + disc_loss, {k: float(v.detach()) for k, v in parts.items()}

    def validate(self) -> Validation:
        rec, cycle = zip(*[[float(v) for v in self._reconstructions(a, b)[:2]] for a, b, _, _ in self.val_batches])
        figures = {"rec": round(float(np.mean(rec)), 6), "cycle": round(float(np.mean(cycle)), 6)}
        return Validation(figures["rec"] + figures["cycle"], figures)
