"""The torch modules traced into the ONNX graphs: thin wrappers that call the trained networks, with the same math
written for onnxruntime.

The traced forwards differ from :mod:`mcm_ldm_core.networks` only in how they are written for onnxruntime:

- in every network, attention is one ``com.microsoft.MultiHeadAttention`` node (onnxruntime's fused CPU kernel)
  instead of the ~25 reshape/transpose/matmul/softmax nodes the exporter writes for ``nn.MultiheadAttention``
  (encoder layers are swapped for `FusedEncoderLayer`, which keeps their parameter names);
- the denoiser's tanh-GELU is one ``com.microsoft.FastGelu`` node (bias included);
- the denoiser's last block computes attention queries, the MLP and the residuals for the N latent-token positions
  only: the C content positions of the last block are never read (the final layer reads the latent tokens).

A guidance-distilled model's denoiser graph (`GuidedDenoiserGraph`) includes its content encoder and takes the
guidance scales as one more input.

Each wrapper holds its network as ``self.net``, so the graph's initializers are named ``net.<state-dict key>``.
Needs torch (export only).
"""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from ..networks import MCMLDM, Denoiser, DenoiserBlock, MotionVAE, StyleEncoder, modulate

CONTRIB_DOMAIN = "com.microsoft"


class FusedAttention(torch.autograd.Function):
    """Scaled dot-product attention of projected q (B, S, D), k, v (B, L, D) over ``heads`` heads -> (B, S, D)."""

    @staticmethod
    def forward(ctx, q: Tensor, k: Tensor, v: Tensor, heads: int) -> Tensor:  # noqa: ARG004 - autograd's signature
        def split(x: Tensor) -> Tensor:  # (B, S, D) -> (B, heads, S, D / heads)
            return x.unflatten(-1, (heads, -1)).transpose(1, 2)

        return F.scaled_dot_product_attention(split(q), split(k), split(v)).transpose(1, 2).flatten(2)

    @staticmethod
    def symbolic(g, q, k, v, heads: int):
        out = g.op(f"{CONTRIB_DOMAIN}::MultiHeadAttention", q, k, v, num_heads_i=heads)
        out.setType(q.type())
        return out


class FastGelu(torch.autograd.Function):
    """tanh-approximated GELU of x + bias (bias (D,) over the last axis)."""

    @staticmethod
    def forward(ctx, x: Tensor, bias: Tensor) -> Tensor:  # noqa: ARG004
        return F.gelu(x + bias, approximate="tanh")

    @staticmethod
    def symbolic(g, x, bias):
        out = g.op(f"{CONTRIB_DOMAIN}::FastGelu", x, bias)
        out.setType(x.type())
        return out


def attention(attn: nn.MultiheadAttention, x: Tensor, query_start: int = 0) -> Tensor:
    """``attn``'s self-attention over tokens x (B, T, D), for the query positions ``query_start:`` only."""
    d_model = attn.embed_dim
    weight, bias = attn.in_proj_weight, attn.in_proj_bias
    if query_start == 0:
        q, k, v = F.linear(x, weight, bias).split(d_model, dim=-1)
    else:
        q = F.linear(x[:, query_start:], weight[:d_model], bias[:d_model])
        k, v = F.linear(x, weight[d_model:], bias[d_model:]).split(d_model, dim=-1)
    return attn.out_proj(FusedAttention.apply(q, k, v, attn.num_heads))


class FusedEncoderLayer(nn.Module):
    """A pre-norm GELU ``nn.TransformerEncoderLayer`` with fused attention: the same submodules under the same names
    (so the same state-dict keys), and the same math."""

    def __init__(self, layer: nn.TransformerEncoderLayer):
        super().__init__()
        if not layer.norm_first or layer.activation is not F.gelu:
            raise ValueError("only pre-norm GELU encoder layers have a fused-attention forward")
        self.self_attn, self.norm1, self.norm2 = layer.self_attn, layer.norm1, layer.norm2
        self.linear1, self.linear2 = layer.linear1, layer.linear2

    def forward(self, x: Tensor) -> Tensor:
        x = x + attention(self.self_attn, self.norm1(x))
        return x + self.linear2(F.gelu(self.linear1(self.norm2(x))))


def with_fused_attention(module: nn.Module) -> nn.Module:
    """A copy of ``module`` whose ``nn.TransformerEncoderLayer``s are `FusedEncoderLayer`s."""
    module = copy.deepcopy(module)
    for parent in list(module.modules()):
        for name, child in list(parent.named_children()):
            if isinstance(child, nn.TransformerEncoderLayer):
                setattr(parent, name, FusedEncoderLayer(child))
    return module


def denoiser_block(block: DenoiserBlock, x: Tensor, c_attn: Tensor, c_mlp: Tensor, keep_from: int = 0) -> Tensor:
    """`DenoiserBlock.forward` with fused attention and FastGelu; returns the token positions ``keep_from:`` only."""
    shift_msa, scale_msa, gate_msa = block.attn_modulation(c_attn).chunk(3, dim=1)
    h = attention(block.attn, modulate(block.norm1(x), shift_msa, scale_msa), query_start=keep_from)
    x = x[:, keep_from:] + gate_msa.unsqueeze(1) * h
    shift_mlp, scale_mlp, gate_mlp = block.mlp_modulation(c_mlp).chunk(3, dim=1)
    first, _, _, second = block.mlp  # Linear, GELU(tanh), Dropout (identity in eval), Linear
    hidden = FastGelu.apply(F.linear(modulate(block.norm2(x), shift_mlp, scale_mlp), first.weight), first.bias)
    return x + gate_mlp.unsqueeze(1) * second(hidden)


def predicted_noise(net: Denoiser, z_t: Tensor, content: Tensor, t_emb: Tensor, style: Tensor,
                    trajectory_emb: Tensor, guidance: Tensor | None = None) -> Tensor:  # fmt: skip
    """`Denoiser.forward` (same arguments and result), the last block reduced to the latent-token positions."""
    x = torch.cat([content, net.input_proj(z_t)], dim=1) + net.pos_embed
    style_emb = net.style_condition(style, guidance)
    c_attn, c_mlp = style_emb + t_emb, trajectory_emb + t_emb
    last = len(net.blocks) - 1
    for k, block in enumerate(net.blocks):
        x = denoiser_block(block, x, c_attn, c_mlp, keep_from=net.content_tokens if k == last else 0)
    return net.final_layer(x, style_emb + trajectory_emb + t_emb)


class _Wrapper(nn.Module):
    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net


class VAEEncoderGraph(_Wrapper):
    def forward(self, features: Tensor) -> tuple[Tensor, Tensor]:
        return self.net.encode(features)


class VAEDecoderGraph(_Wrapper):
    def forward(self, z: Tensor) -> Tensor:
        return self.net.decode(z)


class StyleEncoderGraph(_Wrapper):
    def forward(self, features: Tensor) -> Tensor:
        return self.net(features)


class TrajectoryEncoderGraph(_Wrapper):
    def forward(self, trajectory: Tensor) -> Tensor:
        return self.net.encode_trajectory(trajectory)


class ContentEncoderGraph(_Wrapper):
    def forward(self, z_content: Tensor, t: Tensor) -> Tensor:
        return self.net.content_encoder(z_content, self.net.t_embedder(t))


class DenoiserGraph(_Wrapper):
    def forward(self, z_t: Tensor, t: Tensor, content: Tensor, style: Tensor, trajectory_emb: Tensor) -> Tensor:
        return predicted_noise(self.net.denoiser, z_t, content, self.net.t_embedder(t), style, trajectory_emb)


class GuidedDenoiserGraph(_Wrapper):
    """The content encoder and denoiser of a guidance-input model in one graph (one pass per step: no guidance
    halves share the content tokens), with the guidance scales w (B,) float32 as one more input."""

    def forward(self, z_t: Tensor, t: Tensor, z_content: Tensor, style: Tensor, trajectory_emb: Tensor,
                guidance: Tensor) -> Tensor:  # fmt: skip
        t_emb = self.net.t_embedder(t)
        content = self.net.content_encoder(z_content, t_emb)
        return predicted_noise(self.net.denoiser, z_t, content, t_emb, style, trajectory_emb, guidance)


def graph_modules(vae: MotionVAE, style: StyleEncoder, ldm: MCMLDM) -> dict[str, nn.Module]:
    """Graph name -> the module to trace (eval mode), on copies of the networks with fused attention."""
    vae, style, ldm = (with_fused_attention(net) for net in (vae, style, ldm))
    modules = {
        "vae_encoder": VAEEncoderGraph(vae),
        "vae_decoder": VAEDecoderGraph(vae),
        "style_encoder": StyleEncoderGraph(style),
        "trajectory_encoder": TrajectoryEncoderGraph(ldm),
    }
    if ldm.denoiser.guidance_embedder is None:
        modules.update(content_encoder=ContentEncoderGraph(ldm), denoiser=DenoiserGraph(ldm))
    else:  # a guidance-distilled model: the content encoder inside the denoiser graph
        modules["denoiser"] = GuidedDenoiserGraph(ldm)
    return {name: module.eval() for name, module in modules.items()}
