"""The evaluation networks in torch: the motion classifier and the 1D-conv + AdaIN baseline (Aberman et al. 2020).

Shapes: B = batch, W = window (frames), F = 263 feature dims, I = classifier input dims, D = channels,
S = style code dims, K = classes. Inputs are windows of normalised features (the data set's normaliser).
"""

from __future__ import annotations

import numpy as np
import torch.nn.functional as F
from torch import Tensor, nn

from ..motion import FEATURE_DIM, LOCAL_VELOCITIES, RIC_POSITIONS, ROOT
from .config import BaselineConfig, ClassifierConfig

# Classifier input: the joint-position part of the features (root, root-relative positions, joint velocities),
# not the IK rotations (swing-only, derived) nor the contacts (thresholded velocities).
CLASSIFIER_DIMS = np.r_[ROOT, RIC_POSITIONS, LOCAL_VELOCITIES]  # 4 + 63 + 66 = 133 dims
LEAKY_SLOPE = 0.2


def conv1d(in_dim: int, out_dim: int, kernel: int, stride: int = 1) -> nn.Conv1d:
    """A temporal convolution with 'same' padding by edge repetition (``stride`` 2 halves the frames)."""
    return nn.Conv1d(in_dim, out_dim, kernel, stride=stride, padding=kernel // 2, padding_mode="replicate")


class MotionClassifier(nn.Module):
    """Windows (B, W, I) -> embedding (B, E) -> logits (B, K): conv layers (all but the first halve the frames),
    GroupNorm + GELU, mean over time, a linear embedding, dropout, a linear classifier."""

    def __init__(self, cfg: ClassifierConfig, num_classes: int):
        super().__init__()
        layers: list[nn.Module] = []
        in_dim = len(CLASSIFIER_DIMS)
        for i in range(cfg.layers):
            layers += [conv1d(in_dim, cfg.channels, cfg.kernel, 1 if i == 0 else 2), nn.GroupNorm(8, cfg.channels),
                       nn.GELU()]  # fmt: skip
            in_dim = cfg.channels
        self.convs = nn.Sequential(*layers)
        self.embedding = nn.Linear(cfg.channels, cfg.embed_dim)
        self.dropout = nn.Dropout(cfg.dropout)
        self.head = nn.Linear(cfg.embed_dim, num_classes)

    def embed(self, x: Tensor) -> Tensor:
        """(B, W, I) -> (B, E)."""
        h = self.convs(x.transpose(1, 2))  # (B, D, W / 2^(layers-1))
        return F.gelu(self.embedding(h.mean(dim=2)))

    def forward(self, x: Tensor) -> Tensor:
        """(B, W, I) -> logits (B, K)."""
        return self.head(self.dropout(self.embed(x)))


class Classifiers(nn.Module):
    """The content and the style classifier, saved together (``content.*``, ``style.*``)."""

    def __init__(self, cfg: ClassifierConfig, num_contents: int, num_styles: int):
        super().__init__()
        self.content = MotionClassifier(cfg, num_contents)
        self.style = MotionClassifier(cfg, num_styles)


#################################################################################
#                      The AdaIN baseline (Aberman et al. 2020)                 #
#################################################################################


def adain(x: Tensor, scale: Tensor, shift: Tensor) -> Tensor:
    """Adaptive instance norm: x (B, D, T) normalised over T per channel, then * (1 + scale) + shift, (B, D)."""
    return F.instance_norm(x) * (1.0 + scale[:, :, None]) + shift[:, :, None]


class ContentEncoder(nn.Module):
    """Features (B, W, F) -> content code (B, D, W / 2^n): convs with InstanceNorm (removes per-clip statistics)."""

    def __init__(self, cfg: BaselineConfig):
        super().__init__()
        layers: list[nn.Module] = [conv1d(FEATURE_DIM, cfg.channels, cfg.kernel), nn.InstanceNorm1d(cfg.channels),
                                   nn.LeakyReLU(LEAKY_SLOPE)]  # fmt: skip
        for _ in range(cfg.downsample_layers):
            layers += [conv1d(cfg.channels, cfg.channels, cfg.kernel, 2), nn.InstanceNorm1d(cfg.channels),
                       nn.LeakyReLU(LEAKY_SLOPE)]  # fmt: skip
        self.net = nn.Sequential(*layers)

    def forward(self, x: Tensor) -> Tensor:
        return self.net(x.transpose(1, 2))


class StyleCoder(nn.Module):
    """Features (B, W, F) -> style code (B, S): convs without normalisation, mean over time, linear."""

    def __init__(self, cfg: BaselineConfig):
        super().__init__()
        layers: list[nn.Module] = [conv1d(FEATURE_DIM, cfg.channels, cfg.kernel), nn.LeakyReLU(LEAKY_SLOPE)]
        for _ in range(cfg.downsample_layers):
            layers += [conv1d(cfg.channels, cfg.channels, cfg.kernel, 2), nn.LeakyReLU(LEAKY_SLOPE)]
        self.net = nn.Sequential(*layers)
        self.out = nn.Linear(cfg.channels, cfg.style_dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.out(self.net(x.transpose(1, 2)).mean(dim=2))


class AdaINDecoder(nn.Module):
    """Content code (B, D, n) + style code (B, S) -> features (B, W, F): per level AdaIN (scale and shift from the
    style code) + LeakyReLU + conv, then x2 nearest upsampling; a final conv to the features."""

    def __init__(self, cfg: BaselineConfig):
        super().__init__()
        levels = cfg.downsample_layers + 1
        self.channels = cfg.channels
        self.adain_params = nn.Linear(cfg.style_dim, 2 * cfg.channels * levels)
        self.convs = nn.ModuleList([conv1d(cfg.channels, cfg.channels, cfg.kernel) for _ in range(levels)])
        self.out = conv1d(cfg.channels, FEATURE_DIM, cfg.kernel)

    def forward(self, content: Tensor, style: Tensor) -> Tensor:
        params = self.adain_params(style).chunk(2 * len(self.convs), dim=1)  # 2 * levels x (B, D)
        x = content  # (B, D, n)
        for level, conv in enumerate(self.convs):
            x = conv(F.leaky_relu(adain(x, params[2 * level], params[2 * level + 1]), LEAKY_SLOPE))
            if level + 1 < len(self.convs):
                x = F.interpolate(x, scale_factor=2, mode="nearest")  # (B, D, 2n)
        return self.out(x).transpose(1, 2)  # (B, F, W) -> (B, W, F)


class StyleDiscriminator(nn.Module):
    """Features (B, W, F) -> one real/fake score per style (B, K) (LSGAN; a sample is judged by its style's head)."""

    def __init__(self, cfg: BaselineConfig, num_styles: int):
        super().__init__()
        layers: list[nn.Module] = [conv1d(FEATURE_DIM, cfg.channels, cfg.kernel), nn.LeakyReLU(LEAKY_SLOPE)]
        for _ in range(cfg.downsample_layers):
            layers += [conv1d(cfg.channels, cfg.channels, cfg.kernel, 2), nn.LeakyReLU(LEAKY_SLOPE)]
        self.net = nn.Sequential(*layers)
        self.heads = nn.Linear(cfg.channels, num_styles)

    def forward(self, x: Tensor) -> Tensor:
        return self.heads(self.net(x.transpose(1, 2)).mean(dim=2))


class AdaINBaseline(nn.Module):
    """The baseline's generator: content encoder, style coder and decoder (the discriminator trains beside it)."""

    def __init__(self, cfg: BaselineConfig, window: int):
        super().__init__()
        if window % (2**cfg.downsample_layers) != 0:
            raise ValueError(f"baseline: window {window} is not a multiple of {2**cfg.downsample_layers}")
        self.content_encoder = ContentEncoder(cfg)
        self.style_coder = StyleCoder(cfg)
        self.decoder = AdaINDecoder(cfg)

    def transfer(self, content: Tensor, style_code: Tensor) -> Tensor:
        """Content windows (B, W, F), style codes (B, S) -> stylized windows (B, W, F)."""
        return self.decoder(self.content_encoder(content), style_code)

    def forward(self, content: Tensor, style: Tensor) -> Tensor:
        """Content and style windows (B, W, F) each -> stylized windows (B, W, F)."""
        return self.transfer(content, self.style_coder(style))
