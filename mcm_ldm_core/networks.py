"""The MCM-LDM networks in torch: motion VAE, style encoder, and the multi-condition latent denoiser.

Modelled on DiT's ``models.py`` (Peebles & Xie): AdaLN-Zero blocks whose gates start at zero, so every block is
the identity at initialisation. All networks work on fixed windows of ``window`` normalised feature rows (20 fps);
shapes use B = batch, W = window (frames), F = 263 feature dims, n = W // downsample tokens, N = latent tokens,
L = latent dim, D = model width, C = content tokens, E = style embedding dim.

Everything here exports to ONNX (opset 17): no data-dependent Python control flow in any ``forward``.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mcm_ldm_core.config import DenoiserConfig, ModelConfig, StyleEncoderConfig, VAEConfig
from mcm_ldm_core.motion import ROOT_LINEAR_VELOCITY, ROOT_YAW_VELOCITY

TRAJECTORY_DIM = ROOT_LINEAR_VELOCITY.stop - ROOT_YAW_VELOCITY.start  # root yaw velocity + x/z velocity (dims 0..2)
TOKEN_INIT_STD = 0.02  # learned positional embeddings and tokens (ViT/BERT)
MAX_PERIOD = 10_000.0  # longest period of the sinusoidal timestep features (Transformer/DDPM)
# The guidance scale w (0..6 in practice) is multiplied by this before its sinusoidal features, so that it spans
# about as many periods of those features as the timesteps (0..999) do.
GUIDANCE_FEATURE_SCALE = 100.0


def modulate(x: Tensor, shift: Tensor, scale: Tensor) -> Tensor:
    """AdaLN modulation of tokens x (B, T, D) by per-sample shift and scale (B, D)."""
    return x * (1 + scale.unsqueeze(1)) + shift.unsqueeze(1)


def sample_latent(mu: Tensor, logvar: Tensor, generator: torch.Generator | None = None) -> Tensor:
    """z = mu + exp(logvar / 2) * eps with eps ~ N(0, 1), all (B, N, L) (the reparameterisation trick)."""
    eps = torch.randn(mu.shape, generator=generator, dtype=mu.dtype, device=mu.device)
    return mu + torch.exp(0.5 * logvar) * eps


def tokens_per_window(window: int, downsample: int, what: str) -> int:
    """n = window // downsample; a ValueError unless downsample divides window."""
    if downsample < 1 or window % downsample != 0:
        raise ValueError(f"{what}: window {window} is not a multiple of downsample {downsample}")
    return window // downsample


def learned_tokens(count: int, d_model: int) -> nn.Parameter:
    """``count`` learned vectors (1, count, D): positional embeddings, summary tokens, queries."""
    return nn.Parameter(nn.init.trunc_normal_(torch.empty(1, count, d_model), std=TOKEN_INIT_STD))


def encoder_layer(d_model: int, heads: int, ff_dim: int, dropout: float) -> nn.TransformerEncoderLayer:
    """One pre-norm (norm_first) batch-first transformer encoder layer with GELU."""
    return nn.TransformerEncoderLayer(
        d_model, heads, ff_dim, dropout, activation="gelu", batch_first=True, norm_first=True
    )


#################################################################################
#                       Transformers and Temporal (De)Convolution               #
#################################################################################


class Transformer(nn.Module):
    """A stack of pre-norm encoder layers (each initialised independently) and a final LayerNorm."""

    def __init__(self, d_model: int, heads: int, ff_dim: int, layers: int, dropout: float):
        super().__init__()
        self.layers = nn.ModuleList([encoder_layer(d_model, heads, ff_dim, dropout) for _ in range(layers)])
        self.norm = nn.LayerNorm(d_model)

    def forward(self, x: Tensor) -> Tensor:
        """(B, T, D) -> (B, T, D)."""
        for layer in self.layers:
            x = layer(x)
        return self.norm(x)


class SkipTransformer(nn.Module):
    """MLD's transformer with long skips: the i-th layer's output is concatenated into the i-th layer from the end.

    With ``layers = 2 h + m`` (m = layers % 2): h input layers, m middle layers, h output layers; each output layer
    first projects [x ; skip] (2D) back to D.
    """

    def __init__(self, d_model: int, heads: int, ff_dim: int, layers: int, dropout: float):
        super().__init__()
        half = layers // 2
        self.input_layers = nn.ModuleList([encoder_layer(d_model, heads, ff_dim, dropout) for _ in range(half)])
        self.middle_layers = nn.ModuleList(
            [encoder_layer(d_model, heads, ff_dim, dropout) for _ in range(layers - 2 * half)]
        )
        self.output_layers = nn.ModuleList([encoder_layer(d_model, heads, ff_dim, dropout) for _ in range(half)])
        self.skip_projections = nn.ModuleList([nn.Linear(2 * d_model, d_model) for _ in range(half)])
        self.norm = nn.LayerNorm(d_model)

    def forward(self, x: Tensor) -> Tensor:
        """(B, T, D) -> (B, T, D)."""
        skips = []
        for layer in self.input_layers:
            x = layer(x)
            skips.append(x)
        for layer in self.middle_layers:
            x = layer(x)
        for layer, projection in zip(self.output_layers, self.skip_projections):
            x = projection(torch.cat([x, skips.pop()], dim=-1))  # (B, T, 2D) -> (B, T, D)
            x = layer(x)
        return self.norm(x)


class TemporalDownsample(nn.Module):
    """Frames (B, W, F) -> tokens (B, W // stride, D): a strided Conv1d over time (stride 1: a per-frame linear).

    The kernel spans stride + 2 * (stride // 2) frames (neighbouring tokens overlap), edges padded by repetition.
    """

    def __init__(self, in_dim: int, d_model: int, stride: int):
        super().__init__()
        self.conv = nn.Conv1d(
            in_dim, d_model, stride + 2 * (stride // 2), stride=stride, padding=stride // 2, padding_mode="replicate"
        )

    def forward(self, x: Tensor) -> Tensor:
        return self.conv(x.transpose(1, 2)).transpose(1, 2)  # (B, F, W) -> (B, D, n) -> (B, n, D)


class TemporalUpsample(nn.Module):
    """Tokens (B, n, D) -> frames (B, n * stride, D): the transposed counterpart of ``TemporalDownsample``."""

    def __init__(self, d_model: int, stride: int):
        super().__init__()
        self.conv = nn.ConvTranspose1d(d_model, d_model, stride + 2 * (stride // 2), stride=stride, padding=stride // 2)

    def forward(self, x: Tensor) -> Tensor:
        return self.conv(x.transpose(1, 2)).transpose(1, 2)  # (B, D, n) -> (B, D, W) -> (B, W, D)


#################################################################################
#                                   Motion VAE                                  #
#################################################################################


class MotionVAE(nn.Module):
    """Motion VAE: features (B, W, F) <-> latent tokens (B, N, L), MLD-style transformers with long skips.

    Two latent layouts (``cfg.latent_tokens``):
    - ``> 0`` (query mode, MLD/paper): 2N learned query tokens (N for mu, N for logvar) are prepended to the n frame
      tokens; the decoder appends n learned frame queries to the N latent tokens and reads the frames back.
    - ``0`` (patch mode): one latent token per downsampled frame (N = n), time-aligned; mu/logvar per token.
    """

    def __init__(self, cfg: VAEConfig, window: int):
        super().__init__()
        self.frames = tokens_per_window(window, cfg.downsample, "vae")
        self.query_mode = cfg.latent_tokens > 0
        self.latent_tokens = cfg.latent_tokens if self.query_mode else self.frames
        d_model, n_latent = cfg.d_model, self.latent_tokens
        # Encoder: frames -> tokens -> [mu queries ; logvar queries ; frame tokens] -> transformer -> mu, logvar.
        self.downsample = TemporalDownsample(cfg.feature_dim, d_model, cfg.downsample)
        if self.query_mode:
            self.distribution_queries = learned_tokens(2 * n_latent, d_model)
        encoder_tokens = 2 * n_latent + self.frames if self.query_mode else self.frames
        self.encoder_pos_embed = learned_tokens(encoder_tokens, d_model)
        self.encoder = SkipTransformer(d_model, cfg.heads, cfg.ff_dim, cfg.encoder_layers, cfg.dropout)
        self.mu_head = nn.Linear(d_model, cfg.latent_dim)
        self.logvar_head = nn.Linear(d_model, cfg.latent_dim)
        # Decoder: z -> [latent tokens ; frame queries] -> transformer -> frame tokens -> frames -> features.
        self.latent_proj = nn.Linear(cfg.latent_dim, d_model)
        self.decoder_pos_embed = learned_tokens(n_latent, d_model)
        if self.query_mode:
            self.frame_queries = learned_tokens(self.frames, d_model)
        self.decoder = SkipTransformer(d_model, cfg.heads, cfg.ff_dim, cfg.decoder_layers, cfg.dropout)
        self.upsample = TemporalUpsample(d_model, cfg.downsample)
        self.output_head = nn.Sequential(nn.GELU(), nn.Linear(d_model, cfg.feature_dim))

    def encode(self, feats: Tensor) -> tuple[Tensor, Tensor]:
        """Normalised features (B, W, F) -> mu, logvar (B, N, L)."""
        x = self.downsample(feats)  # (B, n, D)
        if self.query_mode:
            queries = self.distribution_queries.expand(x.shape[0], -1, -1)  # (B, 2N, D)
            x = torch.cat([queries, x], dim=1)  # (B, 2N + n, D)
        x = self.encoder(x + self.encoder_pos_embed)
        if self.query_mode:
            mu_tokens = x[:, : self.latent_tokens]  # (B, N, D)
            logvar_tokens = x[:, self.latent_tokens : 2 * self.latent_tokens]  # (B, N, D)
        else:
            mu_tokens = logvar_tokens = x  # (B, N = n, D)
        return self.mu_head(mu_tokens), self.logvar_head(logvar_tokens)

    def decode(self, z: Tensor) -> Tensor:
        """Latent tokens (B, N, L) -> normalised features (B, W, F)."""
        x = self.latent_proj(z) + self.decoder_pos_embed  # (B, N, D)
        if self.query_mode:
            queries = self.frame_queries.expand(x.shape[0], -1, -1)  # (B, n, D)
            x = torch.cat([x, queries], dim=1)  # (B, N + n, D)
        x = self.decoder(x)[:, -self.frames :]  # (B, n, D): the frame positions
        return self.output_head(self.upsample(x))  # (B, W, D) -> (B, W, F)

    def forward(self, feats: Tensor, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor, Tensor]:
        """Features (B, W, F) -> reconstruction (B, W, F) of a sampled z, mu, logvar (B, N, L)."""
        mu, logvar = self.encode(feats)
        return self.decode(sample_latent(mu, logvar, generator)), mu, logvar


#################################################################################
#                                 Style Encoder                                 #
#################################################################################


class StyleEncoder(nn.Module):
    """Style extractor (MotionCLIP-like): features (B, W, F) -> unit style embedding (B, E) from a summary token."""

    def __init__(self, cfg: StyleEncoderConfig, window: int):
        super().__init__()
        frames = tokens_per_window(window, cfg.downsample, "style")
        self.downsample = TemporalDownsample(cfg.feature_dim, cfg.d_model, cfg.downsample)
        self.summary_token = learned_tokens(1, cfg.d_model)
        self.pos_embed = learned_tokens(1 + frames, cfg.d_model)
        self.transformer = Transformer(cfg.d_model, cfg.heads, cfg.ff_dim, cfg.layers, cfg.dropout)
        self.head = nn.Linear(cfg.d_model, cfg.embed_dim)

    def forward(self, feats: Tensor) -> Tensor:
        """Normalised features (B, W, F) -> L2-normalised embedding (B, E)."""
        x = self.downsample(feats)  # (B, n, D)
        summary = self.summary_token.expand(x.shape[0], -1, -1)  # (B, 1, D)
        x = self.transformer(torch.cat([summary, x], dim=1) + self.pos_embed)  # (B, 1 + n, D)
        return F.normalize(self.head(x[:, 0]), dim=-1)  # (B, E)


#################################################################################
#               Embedding Layers for Timesteps, Content and Trajectory          #
#################################################################################


class TimestepEmbedder(nn.Module):
    """Diffusion steps (B,) -> vectors (B, D): sinusoidal features (cos, sin) of ``input_scale * t`` followed by an
    MLP (DiT)."""

    def __init__(self, d_model: int, input_scale: float = 1.0):
        super().__init__()
        half = d_model // 2
        frequencies = torch.exp(-math.log(MAX_PERIOD) * torch.arange(half, dtype=torch.float32) / half)
        self.register_buffer("frequencies", frequencies, persistent=False)  # (D/2,)
        self.input_scale = input_scale
        self.mlp = nn.Sequential(nn.Linear(2 * half, d_model), nn.SiLU(), nn.Linear(d_model, d_model))

    def forward(self, t: Tensor) -> Tensor:
        """Steps t (B,) (integers, or floats for a subclass) -> (B, D)."""
        args = (self.input_scale * t[:, None]).to(self.frequencies.dtype) * self.frequencies[None]  # (B, D/2)
        return self.mlp(torch.cat([torch.cos(args), torch.sin(args)], dim=-1))  # (B, D)


class GuidanceEmbedder(TimestepEmbedder):
    """Guidance scales w (B,) float -> vectors (B, D): the timestep embedder's features of
    ``GUIDANCE_FEATURE_SCALE * w``; its MLP's last layer starts at zero (a student initialised from a teacher starts
    as the teacher)."""

    def __init__(self, d_model: int):
        super().__init__(d_model, input_scale=GUIDANCE_FEATURE_SCALE)

    def zero_output(self) -> None:
        nn.init.zeros_(self.mlp[-1].weight)
        nn.init.zeros_(self.mlp[-1].bias)


class ContentEncoder(nn.Module):
    """The StyleRemover: InstanceNorm over the N latent tokens (per channel), transformer, linear map N -> C tokens.

    The instance norm removes each channel's mean and scale over the tokens (first-order style statistics); the
    timestep embedding and a learned positional encoding are added before the transformer. With
    ``cfg.style_remover`` false (the ablation) there is neither instance norm nor transformer: the raw content
    latent is projected, positioned and mapped to C tokens.
    """

    def __init__(self, cfg: DenoiserConfig, latent_dim: int, latent_tokens: int):
        super().__init__()
        self.style_remover = cfg.style_remover
        self.style_norm = nn.InstanceNorm1d(latent_dim, affine=False)
        self.input_proj = nn.Linear(latent_dim, cfg.d_model)
        self.pos_embed = learned_tokens(latent_tokens, cfg.d_model)
        if cfg.style_remover:
            ff_dim = int(cfg.d_model * cfg.mlp_ratio)
            self.transformer = Transformer(cfg.d_model, cfg.heads, ff_dim, cfg.content_layers, cfg.dropout)
        self.token_map = nn.Linear(latent_tokens, cfg.content_tokens)

    def forward(self, z_content: Tensor, t_emb: Tensor) -> Tensor:
        """Content latent (B, N, L), timestep embedding (B, D) -> content tokens (B, C, D)."""
        z = z_content
        if self.style_remover:
            z = self.style_norm(z.transpose(1, 2)).transpose(1, 2)  # (B, L, N) normalised over N -> (B, N, L)
        x = self.input_proj(z) + t_emb.unsqueeze(1) + self.pos_embed  # (B, N, D)
        if self.style_remover:
            x = self.transformer(x)  # (B, N, D)
        return self.token_map(x.transpose(1, 2)).transpose(1, 2)  # (B, D, N) -> (B, D, C) -> (B, C, D)


class TrajectoryEncoder(nn.Module):
    """Root trajectory (B, W, 3) -> embedding (B, D): a transformer with a learned summary token."""

    def __init__(self, cfg: DenoiserConfig, window: int):
        super().__init__()
        self.input_proj = nn.Linear(TRAJECTORY_DIM, cfg.d_model)
        self.summary_token = learned_tokens(1, cfg.d_model)
        self.pos_embed = learned_tokens(1 + window, cfg.d_model)
        ff_dim = int(cfg.d_model * cfg.mlp_ratio)
        self.transformer = Transformer(cfg.d_model, cfg.heads, ff_dim, cfg.trajectory_layers, cfg.dropout)

    def forward(self, trajectory: Tensor) -> Tensor:
        """Normalised root dims 0..2 (B, W, 3) -> (B, D)."""
        x = self.input_proj(trajectory)  # (B, W, D)
        summary = self.summary_token.expand(x.shape[0], -1, -1)  # (B, 1, D)
        x = self.transformer(torch.cat([summary, x], dim=1) + self.pos_embed)  # (B, 1 + W, D)
        return x[:, 0]  # (B, D)


#################################################################################
#                                 Core Denoiser                                 #
#################################################################################


class DenoiserBlock(nn.Module):
    """A DiT block with two conditions: c_attn modulates the attention branch, c_mlp the MLP branch (AdaLN-Zero)."""

    def __init__(self, d_model: int, heads: int, mlp_ratio: float, dropout: float):
        super().__init__()
        hidden = int(d_model * mlp_ratio)
        self.norm1 = nn.LayerNorm(d_model, elementwise_affine=False)
        self.attn = nn.MultiheadAttention(d_model, heads, dropout=dropout, batch_first=True)
        self.norm2 = nn.LayerNorm(d_model, elementwise_affine=False)
        self.mlp = nn.Sequential(
            nn.Linear(d_model, hidden), nn.GELU(approximate="tanh"), nn.Dropout(dropout), nn.Linear(hidden, d_model)
        )
        self.attn_modulation = nn.Sequential(nn.SiLU(), nn.Linear(d_model, 3 * d_model))
        self.mlp_modulation = nn.Sequential(nn.SiLU(), nn.Linear(d_model, 3 * d_model))

    def forward(self, x: Tensor, c_attn: Tensor, c_mlp: Tensor) -> Tensor:
        """Tokens (B, T, D), conditions (B, D) each -> (B, T, D)."""
        shift_msa, scale_msa, gate_msa = self.attn_modulation(c_attn).chunk(3, dim=1)  # 3 x (B, D)
        h = modulate(self.norm1(x), shift_msa, scale_msa)  # (B, T, D)
        x = x + gate_msa.unsqueeze(1) * self.attn(h, h, h, need_weights=False)[0]
        shift_mlp, scale_mlp, gate_mlp = self.mlp_modulation(c_mlp).chunk(3, dim=1)  # 3 x (B, D)
        return x + gate_mlp.unsqueeze(1) * self.mlp(modulate(self.norm2(x), shift_mlp, scale_mlp))


class FinalLayer(nn.Module):
    """The final layer: AdaLN (shift, scale) and a linear map D -> L per token."""

    def __init__(self, d_model: int, latent_dim: int):
        super().__init__()
        self.norm_final = nn.LayerNorm(d_model, elementwise_affine=False)
        self.linear = nn.Linear(d_model, latent_dim)
        self.modulation = nn.Sequential(nn.SiLU(), nn.Linear(d_model, 2 * d_model))

    def forward(self, x: Tensor, c: Tensor) -> Tensor:
        """Tokens (B, T, D), condition (B, D) -> (B, T, L)."""
        shift, scale = self.modulation(c).chunk(2, dim=1)  # 2 x (B, D)
        return self.linear(modulate(self.norm_final(x), shift, scale))


class Denoiser(nn.Module):
    """The multi-condition DiT: [content tokens ; noisy latent tokens] with style and trajectory AdaLN-Zero.

    Per block: c_attn = style_proj(style) + t_emb, c_mlp = trajectory_emb + t_emb; the final layer is modulated by
    t_emb + style_proj(style) + trajectory_emb and reads the N latent-token positions. The null style is zeros.
    With ``cfg.guidance_input`` (a guidance-distilled student) the guidance embedding g_emb of the scale w is added
    to the style condition: c_attn = style_proj(style) + g_emb + t_emb, and the same in the final layer's.
    """

    def __init__(self, cfg: DenoiserConfig, latent_dim: int, latent_tokens: int, style_dim: int):
        super().__init__()
        self.content_tokens = cfg.content_tokens
        self.input_proj = nn.Linear(latent_dim, cfg.d_model)
        self.style_proj = nn.Linear(style_dim, cfg.d_model)
        self.pos_embed = learned_tokens(cfg.content_tokens + latent_tokens, cfg.d_model)
        self.blocks = nn.ModuleList(
            [DenoiserBlock(cfg.d_model, cfg.heads, cfg.mlp_ratio, cfg.dropout) for _ in range(cfg.blocks)]
        )
        self.final_layer = FinalLayer(cfg.d_model, latent_dim)
        self.guidance_embedder = GuidanceEmbedder(cfg.d_model) if cfg.guidance_input else None
        self.initialize_weights()

    def initialize_weights(self) -> None:
        """Xavier-uniform linear layers with zero biases, then AdaLN-Zero.

        AdaLN-Zero: every modulation layer (weights and biases) starts at zero, so shift = scale = gate = 0 and each
        block returns x + 0 * attn(...) + 0 * mlp(...) = x exactly; the final linear layer starts at zero too, so
        the predicted noise is exactly 0 at initialisation.
        """

        def _basic_init(module: nn.Module) -> None:
            if isinstance(module, nn.Linear):
                nn.init.xavier_uniform_(module.weight)
                if module.bias is not None:
                    nn.init.zeros_(module.bias)

        self.apply(_basic_init)
        for block in self.blocks:
            for modulation in (block.attn_modulation, block.mlp_modulation):
                nn.init.zeros_(modulation[-1].weight)
                nn.init.zeros_(modulation[-1].bias)
        nn.init.zeros_(self.final_layer.modulation[-1].weight)
        nn.init.zeros_(self.final_layer.modulation[-1].bias)
        nn.init.zeros_(self.final_layer.linear.weight)
        nn.init.zeros_(self.final_layer.linear.bias)
        if self.guidance_embedder is not None:
            self.guidance_embedder.zero_output()

    def style_condition(self, style: Tensor, guidance: Tensor | None) -> Tensor:
        """style_proj(style) (+ g_emb(w) with ``guidance_input``): (B, E), w (B,) -> (B, D)."""
        style_emb = self.style_proj(style)  # (B, D)
        if self.guidance_embedder is None:
            return style_emb
        if guidance is None:
            raise ValueError("this denoiser takes the guidance scale as an input (guidance_input): pass guidance")
        return style_emb + self.guidance_embedder(guidance)

    def forward(self, z_t: Tensor, content: Tensor, t_emb: Tensor, style: Tensor, trajectory_emb: Tensor,
                guidance: Tensor | None = None) -> Tensor:  # fmt: skip
        """Predicted noise (B, N, L).

        z_t: noisy latent (B, N, L); content: content tokens (B, C, D); t_emb: timestep embedding (B, D);
        style: style embedding (B, E), zeros for the null style; trajectory_emb: (B, D); guidance: scales w (B,)
        float, only (and always) with ``guidance_input``.
        """
        x = torch.cat([content, self.input_proj(z_t)], dim=1) + self.pos_embed  # (B, C + N, D)
        style_emb = self.style_condition(style, guidance)  # (B, D)
        c_attn = style_emb + t_emb  # (B, D)
        c_mlp = trajectory_emb + t_emb  # (B, D)
        for block in self.blocks:
            x = block(x, c_attn, c_mlp)  # (B, C + N, D)
        return self.final_layer(x[:, self.content_tokens :], style_emb + trajectory_emb + t_emb)  # (B, N, L)


class MCMLDM(nn.Module):
    """The latent diffusion network: timestep embedder, content encoder, trajectory encoder and denoiser."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        tokens_per_window(cfg.window, cfg.vae.downsample, "vae")
        latent_dim, latent_tokens = cfg.vae.latent_dim, cfg.latent_tokens
        self.d_model = cfg.denoiser.d_model
        self.t_embedder = TimestepEmbedder(cfg.denoiser.d_model)
        self.content_encoder = ContentEncoder(cfg.denoiser, latent_dim, latent_tokens)
        with_trajectory = cfg.denoiser.trajectory_condition
        self.trajectory_encoder = TrajectoryEncoder(cfg.denoiser, cfg.window) if with_trajectory else None
        self.denoiser = Denoiser(cfg.denoiser, latent_dim, latent_tokens, cfg.style.embed_dim)

    def encode_trajectory(self, trajectory: Tensor) -> Tensor:
        """Normalised root dims 0..2 (B, W, 3) -> trajectory embedding (B, D); constant over the sampling steps.
        Without the trajectory condition (the ablation) the embedding is zeros: the blocks see the timestep alone."""
        if self.trajectory_encoder is None:
            return trajectory.new_zeros(trajectory.shape[0], self.d_model)
        return self.trajectory_encoder(trajectory)

    def predict_noise(self, z_t: Tensor, t: Tensor, z_content: Tensor, style: Tensor, trajectory_emb: Tensor,
                      guidance: Tensor | None = None) -> Tensor:  # fmt: skip
        """z_t (B, N, L), t (B,) int64, z_content (B, N, L), style (B, E), trajectory_emb (B, D) -> eps (B, N, L);
        ``guidance`` (B,) float: the scales w of a ``guidance_input`` model (which then predicts the guided eps)."""
        t_emb = self.t_embedder(t)  # (B, D)
        content = self.content_encoder(z_content, t_emb)  # (B, C, D)
        return self.denoiser(z_t, content, t_emb, style, trajectory_emb, guidance)

    def forward(self, z_t: Tensor, t: Tensor, z_content: Tensor, style: Tensor, trajectory: Tensor,
                guidance: Tensor | None = None) -> Tensor:  # fmt: skip
        """z_t (B, N, L), t (B,) int64, z_content (B, N, L), style (B, E), trajectory (B, W, 3) -> eps (B, N, L)."""
        return self.predict_noise(z_t, t, z_content, style, self.encode_trajectory(trajectory), guidance)
