"""The three training stages: their batches, losses and validation figures.

``vae``
    Reconstruction MSE on normalised features, the root dims 0..3 weighted ``ROOT_LOSS_WEIGHT`` and the foot
    contacts ``CONTACT_LOSS_WEIGHT`` times the rest (weights renormalised to mean 1, so the loss stays on the
    plain-MSE scale): root velocities are integrated over time, so their small errors become path drift, and the
    contacts drive foot locking. Plus KL to N(0, 1) weighted ``KL_WEIGHT`` = 1e-4 (as MLD). Validation on the
    windows tiling every validation clip, decoded from the posterior mean: feature MSE, MPJPE (mm) of root-relative
    joints, and root drift (m) = the distance between the recovered and the true root XZ at the window's end.
``style``
    Supervised contrastive loss (Khosla et al. 2020) on the merged style labels, temperature
    ``SUPCON_TEMPERATURE``, over batches of several styles with clips of different contents each (same style,
    different content: positives; same content, different style: hard negatives). Content invariance: an adversarial
    content classifier (a small MLP on the embedding) behind a gradient-reversal layer, weight ``ADVERSARY_WEIGHT``:
    the classifier learns to name the content, the encoder is pushed to make that impossible. Validation: the
    contrastive loss on fixed validation batches, and k-NN (k = ``KNN_K``, cosine) style and content accuracy of
    validation clips against the training clips (clip embedding = mean of its windows' embeddings, renormalised).
    At the end: ``style_presets.npz``, per-style mean training-clip embeddings (renormalised).
``ldm``
    The frozen VAE and style encoder feed MCMLDM; epsilon-prediction MSE. A ``paired_fraction`` share of each batch
    is paired through the labels (content: a (C, normal) clip, style: another clip of style S, target and
    trajectory: a (C, S) clip), the rest is self-reconstruction (one window is content, style and target). Validation:
    the same loss on fixed validation batches (fixed windows, steps and noise).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..config import ModelConfig
from ..diffusion import scaled_linear_alphas_cumprod
from ..files import write_atomically
from ..motion import FEATURE_DIM, FOOT_CONTACTS, ROOT, ROOT_LINEAR_VELOCITY, ROOT_YAW_VELOCITY, Normalizer
from ..model_files import STYLE_PRESETS_FILE, save_style_presets
from ..motion import joints_from_features
from ..networks import MCMLDM, MotionVAE, StyleEncoder, sample_latent
from ..windows import ClipWindows
from . import TrainingError
from .loop import RunFolder, Stage, Validation
from .tensors import VALIDATION_SEED, all_tiles, chunks, frozen, tensor

STAGE_INPUTS = {"vae": (), "style": (), "ldm": ("vae", "style"), "distill": (), "classifier": (),
                "baseline": ()}  # weights needed in the run folder  # fmt: skip

KL_WEIGHT = 1e-4
ROOT_LOSS_WEIGHT = 4.0
CONTACT_LOSS_WEIGHT = 2.0

SUPCON_TEMPERATURE = 0.1
CLIPS_PER_STYLE = 8  # style batches: about batch_size / this many styles
ADVERSARY_WEIGHT = 0.3  # gradient-reversal strength of the content adversary
SPREAD_WEIGHT = 3.0  # weight of the within-style spread (content-invariance) term
KNN_K = 5
STYLE_VAL_BATCHES = 4

LDM_VAL_BATCHES = 8
TRAJECTORY = slice(ROOT_YAW_VELOCITY.start, ROOT_LINEAR_VELOCITY.stop)  # dims 0..2: zeroed in content, = trajectory


# ---------------------------------------------------------------------------------------------------------------
# vae
# ---------------------------------------------------------------------------------------------------------------


def feature_loss_weights() -> np.ndarray:
    """Per-dimension reconstruction weights (263,), mean 1."""
    w = np.ones(FEATURE_DIM, dtype=np.float32)
    w[ROOT] = ROOT_LOSS_WEIGHT
    w[FOOT_CONTACTS] = CONTACT_LOSS_WEIGHT
    return w / w.mean()


def kl_divergence(mu: Tensor, logvar: Tensor) -> Tensor:
    """KL(N(mu, exp(logvar)) || N(0, 1)), mean over all latent elements."""
    return -0.5 * torch.mean(1.0 + logvar - mu.pow(2) - logvar.exp())


def motion_errors(recon: np.ndarray, truth: np.ndarray, normalizer: Normalizer) -> dict[str, float]:
    """MPJPE (mm) of root-relative joints and root drift (m: XZ distance at the last frame), over windows of
    normalised features (B, W, 263) each."""
    joints_recon = joints_from_features(normalizer.denormalize(recon))  # (B, W, 22, 3)
    joints_true = joints_from_features(normalizer.denormalize(truth))
    relative = (joints_recon - joints_recon[..., :1, :]) - (joints_true - joints_true[..., :1, :])
    drift = joints_recon[:, -1, 0, [0, 2]] - joints_true[:, -1, 0, [0, 2]]
    return {
        "mpjpe_mm": float(np.linalg.norm(relative, axis=-1).mean() * 1000.0),
        "root_drift_m": float(np.linalg.norm(drift, axis=-1).mean()),
    }


class VAEStage(Stage):
    name = "vae"

    def __init__(self, cfg: ModelConfig, train: ClipWindows, val: ClipWindows, normalizer: Normalizer,
                 device: torch.device):  # fmt: skip
        self.cfg, self.train, self.device, self.normalizer = cfg, train, device, normalizer
        self.batch_size = cfg.train_vae.batch_size
        self.vae = MotionVAE(cfg.vae, window=cfg.window).to(device)
        self.weights = tensor(feature_loss_weights(), device)
        self.val_windows, _ = all_tiles(val)

    @property
    def trainable(self) -> nn.Module:
        return self.vae

    @property
    def exported(self) -> nn.Module:
        return self.vae

    def _objective(self, recon: Tensor, feats: Tensor, mu: Tensor, logvar: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        recon_loss = torch.mean(self.weights * (recon - feats).pow(2))
        kl = kl_divergence(mu, logvar)
        return recon_loss + KL_WEIGHT * kl, recon_loss, kl

    def loss(self, rng: np.random.Generator, generator: torch.Generator) -> tuple[Tensor, dict[str, float]]:
        feats = tensor(self.train.random_windows(self.train.balanced_clips(rng, self.batch_size), rng), self.device)
        mu, logvar = self.vae.encode(feats[self.rows])
        eps = torch.randn((len(feats),) + mu.shape[1:], generator=generator, dtype=mu.dtype, device=mu.device)
        recon = self.vae.decode(mu + torch.exp(0.5 * logvar) * eps[self.rows])  # the reparameterisation trick
        total, recon_loss, kl = self._objective(recon, feats[self.rows], mu, logvar)
        return total, {"recon": float(recon_loss.detach()), "kl": float(kl.detach())}

    def validate(self) -> Validation:
        totals = np.zeros(4)  # objective, weighted recon, kl, plain feature mse (sums over windows)
        recons = []
        for part in chunks(len(self.val_windows)):
            feats = tensor(self.val_windows[part], self.device)
            mu, logvar = self.vae.encode(feats)
            recon = self.vae.decode(mu)
            total, recon_loss, kl = self._objective(recon, feats, mu, logvar)
            mse = torch.mean((recon - feats).pow(2))
            totals += len(feats) * np.array([float(total), float(recon_loss), float(kl), float(mse)])
            recons.append(recon.cpu().numpy())
        totals /= len(self.val_windows)
        figures = {"recon": totals[1], "kl": totals[2], "feature_mse": totals[3]}
        figures.update(motion_errors(np.concatenate(recons), self.val_windows, self.normalizer))
        return Validation(float(totals[0]), {k: round(float(v), 6) for k, v in figures.items()})


# ---------------------------------------------------------------------------------------------------------------
# style
# ---------------------------------------------------------------------------------------------------------------


def supervised_contrastive_loss(embeddings: Tensor, labels: Tensor, temperature: float,
                                neutral: Tensor | None = None) -> Tensor:  # fmt: skip
    """SupCon (Khosla et al. 2020, L_out) over unit embeddings (B, E) with integer labels (B,); anchors without a
    positive are left out. ``neutral`` (B, B) bool marks pairs that are neither positives nor negatives."""
    logits = embeddings @ embeddings.T / temperature  # (B, B)
    self_mask = torch.eye(len(labels), dtype=torch.bool, device=labels.device)
    ignored = self_mask if neutral is None else self_mask | neutral
    logits = logits.masked_fill(ignored, float("-inf"))
    log_prob = logits - torch.logsumexp(logits, dim=1, keepdim=True)
    positives = (labels[:, None] == labels[None, :]) & ~ignored
    counts = positives.sum(dim=1)
    has_positive = counts > 0
    mean_log_prob = torch.where(positives, log_prob, torch.zeros_like(log_prob)).sum(dim=1)
    return -(mean_log_prob[has_positive] / counts[has_positive]).mean()


def style_spread(embeddings: Tensor, styles: Tensor) -> Tensor:
    """Mean squared distance of each embedding (B, E) from its style's batch centroid: what is left inside a style
    cluster is content (and take) information, which the style extractor should not carry."""
    onehot = F.one_hot(styles).to(embeddings.dtype)  # (B, S)
    centroids = (onehot.T @ embeddings) / onehot.sum(dim=0).clamp(min=1)[:, None]  # (S, E)
    return ((embeddings - centroids[styles]) ** 2).sum(dim=1).mean()


class _GradientReversal(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, x: Tensor, strength: float) -> Tensor:
        ctx.strength = strength
        return x.view_as(x)

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Tensor, None]:
        return -ctx.strength * grad, None


class ContentAdversary(nn.Module):
    """A content classifier on style embeddings behind gradient reversal: (B, E) -> content logits (B, contents)."""

    def __init__(self, embed_dim: int, num_contents: int, strength: float):
        super().__init__()
        self.strength = strength
        self.classifier = nn.Sequential(nn.Linear(embed_dim, embed_dim), nn.GELU(), nn.Linear(embed_dim, num_contents))

    def forward(self, embeddings: Tensor) -> Tensor:
        return self.classifier(_GradientReversal.apply(embeddings, self.strength))


def knn_accuracy(query: np.ndarray, query_labels: np.ndarray, base: np.ndarray, base_labels: np.ndarray,
                 k: int = KNN_K, leave_one_out: bool = False,
                 exclude: tuple[np.ndarray, np.ndarray] | None = None) -> float:  # fmt: skip
    """Top-1 accuracy of a k-NN vote (cosine on unit vectors; ties go to the label with the larger summed
    similarity) of ``query`` (Q, E) against ``base`` (M, E). ``leave_one_out``: query and base are the same clips,
    and a clip may not vote for itself. ``exclude`` = (query groups (Q,), base groups (M,)): a base clip of the
    query's own group may not vote (e.g. other takes of the same (content, style) pair)."""
    sims = query @ base.T  # (Q, M)
    if leave_one_out:
        np.fill_diagonal(sims, -np.inf)
    if exclude is not None:
        sims = np.where(exclude[0][:, None] == exclude[1][None, :], -np.inf, sims)
    k = min(k, base.shape[0] - int(leave_one_out))
    nearest = np.argsort(-sims, axis=1)[:, :k]
    correct = 0
    for row, idx in enumerate(nearest):
        votes: dict[int, tuple[int, float]] = {}
        for j in idx:
            count, total = votes.get(int(base_labels[j]), (0, 0.0))
            votes[int(base_labels[j])] = (count + 1, total + float(sims[row, j]))
        correct += max(votes, key=lambda label: votes[label]) == query_labels[row]
    return correct / len(query)


class StyleStage(Stage):
    name = "style"

    def __init__(self, cfg: ModelConfig, train: ClipWindows, val: ClipWindows, device: torch.device):
        self.cfg, self.train, self.val, self.device = cfg, train, val, device
        self.batch_size = cfg.train_style.batch_size
        self.encoder = StyleEncoder(cfg.style, window=cfg.window)
        self.adversary = ContentAdversary(cfg.style.embed_dim, len(train.labels.contents), ADVERSARY_WEIGHT)
        self.networks = nn.ModuleDict({"encoder": self.encoder, "adversary": self.adversary}).to(device)
        rng = np.random.default_rng(VALIDATION_SEED)
        self.val_batches = []
        for _ in range(STYLE_VAL_BATCHES):
            clips = val.style_batch_clips(rng, self.batch_size, CLIPS_PER_STYLE)
            self.val_batches.append((val.random_windows(clips, rng), val.style_ids[clips], val.content_ids[clips]))
        self.train_tiles, self.val_tiles = all_tiles(train), all_tiles(val)

    @property
    def trainable(self) -> nn.Module:
        return self.networks

    @property
    def exported(self) -> nn.Module:
        return self.encoder

    def _objective(self, windows: np.ndarray, style_ids: np.ndarray, content_ids: np.ndarray
                   ) -> tuple[Tensor, Tensor, dict[str, float]]:  # fmt: skip
        """The style extractor's own loss (SupCon across contents + within-style spread) and the adversary's."""
        emb = self.encoder(tensor(windows, self.device))
        styles = torch.from_numpy(style_ids).to(self.device)
        contents = torch.from_numpy(content_ids).to(self.device)
        # Same (content, style) pairs are neutral: positives must share the style across different contents.
        same_pair = (styles[:, None] == styles[None, :]) & (contents[:, None] == contents[None, :])
        supcon = supervised_contrastive_loss(emb, styles, SUPCON_TEMPERATURE, neutral=same_pair)
        spread = style_spread(emb, styles)
        adversary = F.cross_entropy(self.adversary(emb), contents)
        parts = {"supcon": float(supcon.detach()), "spread": float(spread.detach()),
                 "adversary_ce": float(adversary.detach())}  # fmt: skip
        return supcon + SPREAD_WEIGHT * spread, adversary, parts

    def loss(self, rng: np.random.Generator, generator: torch.Generator) -> tuple[Tensor, dict[str, float]]:
        clips = self.train.style_batch_clips(rng, self.batch_size, CLIPS_PER_STYLE)
        windows = self.train.random_windows(clips, rng)
        objective, adversary, parts = self._objective(windows, self.train.style_ids[clips],
                                                      self.train.content_ids[clips])  # fmt: skip
        return objective + adversary, parts

    def clip_embeddings(self, tiles: tuple[np.ndarray, np.ndarray], num_clips: int) -> np.ndarray:
        """Clip embeddings (clips, E): mean of each clip's window embeddings, renormalised."""
        windows, owner = tiles
        emb = np.concatenate([self.encoder(tensor(windows[p], self.device)).cpu().numpy()
                              for p in chunks(len(windows))])  # fmt: skip
        sums = np.zeros((num_clips, emb.shape[1]))
        np.add.at(sums, owner, emb)
        return (sums / np.linalg.norm(sums, axis=1, keepdims=True)).astype(np.float32)

    def validate(self) -> Validation:
        # The model is selected on its own objective (not the adversary's, which it is meant to defeat).
        losses = [float(self._objective(*batch)[0]) for batch in self.val_batches]
        base = self.clip_embeddings(self.train_tiles, len(self.train))
        same = self.val is self.train  # no validation clips: leave-one-out on the training clips
        query = base if same else self.clip_embeddings(self.val_tiles, len(self.val))
        val, train = self.val, self.train
        pairs = (val.content_ids * 1000 + val.style_ids, train.content_ids * 1000 + train.style_ids)
        figures = {}
        for kind in ("style", "content"):
            labels = (getattr(val, f"{kind}_ids"), getattr(train, f"{kind}_ids"))
            figures[f"{kind}_knn_accuracy"] = knn_accuracy(query, labels[0], base, labels[1], leave_one_out=same)
            # The same, with other takes of the query's own (content, style) pair kept out of the vote: any
            # embedding that tells takes of a pair apart from the rest gets the content right otherwise.
            figures[f"{kind}_knn_accuracy_other_pairs"] = knn_accuracy(
                query, labels[0], base, labels[1], leave_one_out=same, exclude=pairs)
        return Validation(float(np.mean(losses)), {k: round(float(v), 4) for k, v in figures.items()})

    def finish(self, run: RunFolder) -> dict[str, Any]:
        presets = style_presets(self.clip_embeddings(self.train_tiles, len(self.train)), self.train)
        write_atomically(run.path / STYLE_PRESETS_FILE, lambda tmp: save_style_presets(tmp, presets))
        return {"style_presets": sorted(presets)}


def style_presets(clip_embeddings: np.ndarray, windows: ClipWindows) -> dict[str, np.ndarray]:
    """Per-style mean of the clip embeddings: style name -> (E,) (saving renormalises them)."""
    presets = {}
    for s, name in enumerate(windows.labels.styles):
        members = clip_embeddings[windows.style_ids == s]
        if len(members):
            presets[name] = members.mean(axis=0)
    return presets


# ---------------------------------------------------------------------------------------------------------------
# ldm
# ---------------------------------------------------------------------------------------------------------------


def add_noise(z0: Tensor, noise: Tensor, t: Tensor, alphas_cumprod: Tensor) -> Tensor:
    """Torch twin of :func:`mcm_ldm_core.diffusion.add_noise`: sqrt(a_t) z0 + sqrt(1 - a_t) noise, t (B,)."""
    a = alphas_cumprod[t].reshape((-1,) + (1,) * (z0.ndim - 1))
    return a.sqrt() * z0 + (1.0 - a).sqrt() * noise


class LDMStage(Stage):
    name = "ldm"

    def __init__(self, cfg: ModelConfig, train: ClipWindows, val: ClipWindows, run: RunFolder, device: torch.device):
        check_inputs(self.name, run)
        self.cfg, self.train, self.device = cfg, train, device
        self.batch_size = cfg.train_ldm.batch_size
        self.vae = frozen(MotionVAE(cfg.vae, window=cfg.window), run.weights("vae"), device)
        self.style_encoder = frozen(StyleEncoder(cfg.style, window=cfg.window), run.weights("style"), device)
        self.model = MCMLDM(cfg).to(device)
        d = cfg.diffusion
        alphas = scaled_linear_alphas_cumprod(d.train_steps, d.beta_start, d.beta_end)
        self.alphas_cumprod = torch.tensor(alphas, dtype=torch.float32, device=device)
        self.val_batches = self._validation_batches(val)

    @property
    def trainable(self) -> nn.Module:
        return self.model

    @property
    def exported(self) -> nn.Module:
        return self.model

    def _window_triples(self, windows: ClipWindows, rng: np.random.Generator
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, Tensor]:  # fmt: skip
        """Content, style and target windows (B, W, 263) each, and the paired rows' mask (B,) (the first rows are
        paired, the rest self-reconstruction)."""
        num_paired = int(round(self.cfg.paired_fraction * self.batch_size)) if windows.can_pair else 0
        content, style, target = windows.paired_clips(rng, num_paired) if num_paired else ([], [], [])
        selves = windows.balanced_clips(rng, self.batch_size - num_paired)
        self_windows = windows.random_windows(selves, rng) if len(selves) else None
        parts = []
        for clips in (content, style, target):
            rows = [windows.random_windows(clips, rng)] if len(clips) else []
            parts.append(np.concatenate(rows + ([self_windows] if self_windows is not None else [])))
        paired = torch.arange(self.batch_size, device=self.device) < num_paired
        return parts[0], parts[1], parts[2], paired

    def _inputs(self, content: np.ndarray, style: np.ndarray, target: np.ndarray, generator: torch.Generator
                ) -> dict[str, Tensor]:  # fmt: skip
        """Network inputs and targets of one batch of windows (noise and dropout from ``generator``)."""
        content_t, style_t, target_t = (tensor(x, self.device) for x in (content, style, target))
        content_t[..., TRAJECTORY] = 0.0
        with torch.no_grad():
            z_content = sample_latent(*self.vae.encode(content_t), generator=generator)
            z0 = sample_latent(*self.vae.encode(target_t), generator=generator)
            style_emb = self.style_encoder(style_t)
        batch = len(z0)
        dropped = torch.rand(batch, generator=generator, device=self.device) < self.cfg.diffusion.style_dropout
        style_emb = style_emb.masked_fill(dropped[:, None], 0.0)
        t = torch.randint(0, self.cfg.diffusion.train_steps, (batch,), generator=generator, device=self.device)
        noise = torch.randn(z0.shape, generator=generator, device=self.device)
        return {"z_t": add_noise(z0, noise, t, self.alphas_cumprod), "t": t, "z_content": z_content,
                "style": style_emb, "trajectory": target_t[..., TRAJECTORY], "noise": noise}  # fmt: skip

    def _losses(self, batch: dict[str, Tensor], paired: Tensor) -> tuple[Tensor, dict[str, float]]:
        eps = self.model(batch["z_t"], batch["t"], batch["z_content"], batch["style"], batch["trajectory"])
        per_row = (eps - batch["noise"]).pow(2).mean(dim=(1, 2))
        rows = per_row.detach()
        parts = {f"{kind}_loss": float(rows[mask].mean()) for kind, mask in (("paired", paired), ("self", ~paired))
                 if mask.any()}  # fmt: skip
        return per_row.mean(), parts

    def loss(self, rng: np.random.Generator, generator: torch.Generator) -> tuple[Tensor, dict[str, float]]:
        content, style, target, paired = self._window_triples(self.train, rng)
        inputs = self._inputs(content, style, target, generator)
        return self._losses({key: value[self.rows] for key, value in inputs.items()}, paired[self.rows])

    def _validation_batches(self, val: ClipWindows) -> list[tuple[dict[str, Tensor], Tensor]]:
        rng = np.random.default_rng(VALIDATION_SEED)
        generator = torch.Generator(device=self.device)
        generator.manual_seed(VALIDATION_SEED)
        batches = []
        for _ in range(LDM_VAL_BATCHES):
            content, style, target, paired = self._window_triples(val, rng)
            batches.append((self._inputs(content, style, target, generator), paired))
        return batches

    def validate(self) -> Validation:
        results = [self._losses(batch, paired) for batch, paired in self.val_batches]
        figures: dict[str, float] = {}
        for key in sorted({k for _, parts in results for k in parts}):
            figures[key] = round(float(np.mean([parts[key] for _, parts in results if key in parts])), 6)
        return Validation(float(np.mean([float(loss) for loss, _ in results])), figures)


def check_inputs(name: str, run: RunFolder) -> None:
    """A TrainingError unless the run folder holds the weights of the stages that ``name`` builds on."""
    missing = [run.weights(s).name for s in STAGE_INPUTS[name] if not run.weights(s).exists()]
    if missing:
        raise TrainingError(f"the {name} stage needs {' and '.join(missing)} in {run.path}: train the "
                            f"{' and '.join(STAGE_INPUTS[name])} stage(s) into the same --out first")  # fmt: skip
