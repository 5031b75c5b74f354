"""Text-visual fusion: cosine cost volume between visual map and prompt templates, then cost aggregation.

Per supplementary Sec. "Text-visual fusion architecture": the visual map is projected to the text
dimension (1x1 conv), the cosine cost volume (N x h x w) is embedded (7x7 conv -> hidden), then two
layers of [window attention, shifted-window attention (projected guidance G concatenated to queries
and keys), text guidance head on a pooled copy of the map, upsampled and summed back].

The paper preset's text guidance head is the authors' (jcorsetti/oryon ``ClassTransformerLayer``,
from CAT-Seg): linear attention over the class tokens with the projected text joining queries and
keys, then an MLP, both pre-norm residual (``text_head="class_attention"``). The lite preset was
trained with a simpler head (``"concat_mlp"``: [visual, text] -> MLP).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from oryon.errors import OryonInputError


@dataclass
class FusionConfig:
    """Paper values (CLIP ViT-L + Swin-B guidance)."""

    visual_dim: int = 1024
    text_dim: int = 768
    cost_dim: int = 768  # common space of the cost volume; paper: the CLIP text dimension
    learn_text_proj: bool = False  # lite: text encoder not aligned with the image -> learned Linear
    num_templates: int = 80
    guidance_dim: int = 512  # channels of G
    guidance_proj_dim: int = 128
    text_guidance_proj_dim: int = 128
    hidden_dim: int = 128
    num_layers: int = 2
    num_heads: int = 4
    window_size: int = 12
    pooling_size: int = 6  # text guidance head works on a (h/p, w/p) map
    mlp_ratio: int = 4
    use_guidance: bool = True  # ablation "w/o cost agg. guidance"
    text_head: str = "class_attention"  # "class_attention" (paper, the authors' layout) | "concat_mlp" (lite)

    def __post_init__(self):
        if self.text_head not in TEXT_HEADS:
            raise OryonInputError(f"fusion.text_head must be one of {', '.join(TEXT_HEADS)}, got {self.text_head!r}")


TEXT_HEADS = ("class_attention", "concat_mlp")
# Additive attention mask value between tokens the cyclic shift made neighbours (Swin's and the authors').
MASKED = -100.0


def _window_partition(x: Tensor, ws: int) -> Tensor:
    """(B, H, W, C) -> (B * nW, ws * ws, C)."""
    b, h, w, c = x.shape
    x = x.view(b, h // ws, ws, w // ws, ws, c).permute(0, 1, 3, 2, 4, 5)
    return x.reshape(-1, ws * ws, c)


def _window_merge(x: Tensor, ws: int, b: int, h: int, w: int) -> Tensor:
    """(B * nW, ws * ws, C) -> (B, H, W, C)."""
    x = x.view(b, h // ws, w // ws, ws, ws, -1).permute(0, 1, 3, 2, 4, 5)
    return x.reshape(b, h, w, -1)


def shifted_window_mask(h: int, w: int, ws: int, shift: int, device=None) -> Tensor:
    """Additive mask (nW, ws*ws, ws*ws): ``MASKED`` between tokens that the cyclic shift made neighbours."""
    labels = torch.zeros(h, w, device=device)
    cuts = (slice(0, -ws), slice(-ws, -shift), slice(-shift, None))
    n = 0
    for sh in cuts:
        for sw in cuts:
            labels[sh, sw] = n
            n += 1
    win = _window_partition(labels.view(1, h, w, 1), ws).squeeze(-1)  # (nW, ws*ws)
    same = win[:, :, None] == win[:, None, :]
    return torch.zeros(same.shape, device=device).masked_fill(~same, MASKED)


class GuidedWindowAttention(nn.Module):
    """Multi-head self-attention inside (shifted) windows; guidance joins queries and keys only."""

    def __init__(self, dim: int, guidance_dim: int, num_heads: int):
        super().__init__()
        self.num_heads = num_heads
        self.q = nn.Linear(dim + guidance_dim, dim)
        self.k = nn.Linear(dim + guidance_dim, dim)
        self.v = nn.Linear(dim, dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: Tensor, guidance: Tensor | None, mask: Tensor | None) -> Tensor:
        """x: (B*nW, L, C), guidance: (B*nW, L, Cg) or None, mask: (nW, L, L) or None."""
        bw, n, c = x.shape
        xg = x if guidance is None else torch.cat([x, guidance], -1)
        heads = lambda t: t.view(bw, n, self.num_heads, -1).transpose(1, 2)  # noqa: E731
        q, k, v = heads(self.q(xg)), heads(self.k(xg)), heads(self.v(x))
        if mask is not None:
            mask = mask.repeat(bw // mask.shape[0], 1, 1).unsqueeze(1)  # (B*nW, 1, L, L)
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
        return self.proj(out.transpose(1, 2).reshape(bw, n, c))


class SwinBlock(nn.Module):
    """Pre-norm (shifted) window attention + MLP, both residual, on a (B, H, W, C) map."""

    def __init__(self, dim: int, guidance_dim: int, num_heads: int, window_size: int, shift: int, mlp_ratio: int):
        super().__init__()
        self.ws, self.shift = window_size, shift
        self.norm1 = nn.LayerNorm(dim)
        self.attn = GuidedWindowAttention(dim, guidance_dim, num_heads)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(nn.Linear(dim, mlp_ratio * dim), nn.GELU(), nn.Linear(mlp_ratio * dim, dim))

    def forward(self, x: Tensor, guidance: Tensor | None) -> Tensor:
        b, h, w, c = x.shape
        ws = self.ws
        if h % ws or w % ws:
            raise OryonInputError(f"feature grid {h}x{w} is not divisible by the window size {ws}")
        shift = self.shift if ws < min(h, w) else 0
        y = self.norm1(x)
        if shift:
            y = torch.roll(y, (-shift, -shift), (1, 2))
            guidance = None if guidance is None else torch.roll(guidance, (-shift, -shift), (1, 2))
        mask = shifted_window_mask(h, w, ws, shift, x.device) if shift else None
        g = None if guidance is None else _window_partition(guidance, ws)
        y = self.attn(_window_partition(y, ws), g, mask)
        y = _window_merge(y, ws, b, h, w)
        if shift:
            y = torch.roll(y, (shift, shift), (1, 2))
        x = x + y
        return x + self.mlp(self.norm2(x))


class ConcatMLPTextHead(nn.Module):
    """Lite head: inject the prompt into a pooled (h/p, w/p) copy of the map: [visual, text] -> MLP, upsample, sum."""

    def __init__(self, dim: int, text_dim: int, pooling_size: int, mlp_ratio: int):
        super().__init__()
        self.pool = pooling_size
        self.norm = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(nn.Linear(dim + text_dim, mlp_ratio * dim), nn.ReLU(), nn.Linear(mlp_ratio * dim, dim))

    def forward(self, x: Tensor, text: Tensor) -> Tensor:
        """x: (B, H, W, C), text: (B, Ct)."""
        b, h, w, _ = x.shape
        p = F.avg_pool2d(x.permute(0, 3, 1, 2), self.pool).permute(0, 2, 3, 1)  # (B, h', w', C)
        t = text[:, None, None, :].expand(-1, p.shape[1], p.shape[2], -1)
        p = p + self.mlp(torch.cat([self.norm(p), t], -1))
        up = F.interpolate(p.permute(0, 3, 1, 2), size=(h, w), mode="bilinear", align_corners=False)
        return x + up.permute(0, 2, 3, 1)


def linear_attention(q: Tensor, k: Tensor, v: Tensor, eps: float = 1e-6) -> Tensor:
    """Linear attention with the elu + 1 feature map ("Transformers are RNNs").

    q: (N, L, H, D), k, v: (N, S, H, D) -> (N, L, H, D). Values are divided by S and the result
    multiplied back, as the authors do against fp16 overflow.
    """
    q, k = F.elu(q) + 1, F.elu(k) + 1
    s = v.shape[1]
    kv = torch.einsum("nshd,nshv->nhdv", k, v / s)
    z = 1 / (torch.einsum("nlhd,nhd->nlh", q, k.sum(1)) + eps)
    return torch.einsum("nlhd,nhdv,nlh->nlhv", q, kv, z) * s


class ClassAttentionTextHead(nn.Module):
    """Paper head on a pooled (h/p, w/p) copy of the map, one token per class (here one: the object).

    x + attn(norm1(x), text) with text joining queries and keys, then + MLP(norm2(x)); upsampled
    bilinearly (corners aligned) and summed back onto the full map.
    """

    def __init__(self, dim: int, text_dim: int, num_heads: int, pooling_size: int, mlp_ratio: int):
        super().__init__()
        self.pool, self.num_heads = pooling_size, num_heads
        self.q = nn.Linear(dim + text_dim, dim)
        self.k = nn.Linear(dim + text_dim, dim)
        self.v = nn.Linear(dim, dim)
        self.mlp = nn.Sequential(nn.Linear(dim, mlp_ratio * dim), nn.ReLU(), nn.Linear(mlp_ratio * dim, dim))
        self.norm1 = nn.LayerNorm(dim)
        self.norm2 = nn.LayerNorm(dim)

    def forward(self, x: Tensor, text: Tensor) -> Tensor:
        """x: (B, H, W, C), text: (B, Ct)."""
        b, h, w, c = x.shape
        p = F.avg_pool2d(x.permute(0, 3, 1, 2), self.pool).permute(0, 2, 3, 1)  # (B, h', w', C)
        hp, wp = p.shape[1:3]
        p = p.reshape(b * hp * wp, 1, c)  # one class token per pooled location
        t = text[:, None, :].expand(-1, hp * wp, -1).reshape(b * hp * wp, 1, -1)
        y = self.norm1(p)
        yt = torch.cat([y, t], -1)
        heads = lambda z: z.view(z.shape[0], z.shape[1], self.num_heads, -1)  # noqa: E731
        p = p + linear_attention(heads(self.q(yt)), heads(self.k(yt)), heads(self.v(y))).flatten(2)
        p = p + self.mlp(self.norm2(p))
        p = p.view(b, hp, wp, c).permute(0, 3, 1, 2)
        up = F.interpolate(p, size=(h, w), mode="bilinear", align_corners=True)
        return x + up.permute(0, 2, 3, 1)


class FusionLayer(nn.Module):
    """[window attention, shifted-window attention, text guidance head]."""

    def __init__(self, cfg: FusionConfig):
        super().__init__()
        gdim = cfg.guidance_proj_dim if cfg.use_guidance else 0
        self.guidance_norm = nn.LayerNorm(gdim) if gdim else None
        args = (cfg.hidden_dim, gdim, cfg.num_heads, cfg.window_size)
        self.window_attn = SwinBlock(*args, shift=0, mlp_ratio=cfg.mlp_ratio)
        self.shifted_attn = SwinBlock(*args, shift=cfg.window_size // 2, mlp_ratio=cfg.mlp_ratio)
        if cfg.text_head == "class_attention":
            self.text_head = ClassAttentionTextHead(
                cfg.hidden_dim, cfg.text_guidance_proj_dim, cfg.num_heads, cfg.pooling_size, cfg.mlp_ratio
            )
        else:
            self.text_head = ConcatMLPTextHead(cfg.hidden_dim, cfg.text_guidance_proj_dim, cfg.pooling_size, cfg.mlp_ratio)

    def forward(self, x: Tensor, guidance: Tensor | None, text: Tensor) -> Tensor:
        g = None if self.guidance_norm is None else self.guidance_norm(guidance)
        x = self.window_attn(x, g)
        x = self.shifted_attn(x, g)
        return self.text_head(x, text)


class TextVisualFusion(nn.Module):
    """(visual (B, Dv, h, w), text (B, N, Dt), G (B, Cg, h, w)) -> cost features (B, hidden, h, w)."""

    def __init__(self, cfg: FusionConfig):
        super().__init__()
        self.cfg = cfg
        if not cfg.learn_text_proj and cfg.cost_dim != cfg.text_dim:
            raise OryonInputError("cost_dim must equal text_dim unless learn_text_proj is set")
        self.visual_proj = nn.Conv2d(cfg.visual_dim, cfg.cost_dim, 1)
        self.text_proj = nn.Linear(cfg.text_dim, cfg.cost_dim) if cfg.learn_text_proj else None
        self.cost_embed = nn.Conv2d(cfg.num_templates, cfg.hidden_dim, 7, padding=3)
        self.guidance_proj = (
            nn.Sequential(nn.Conv2d(cfg.guidance_dim, cfg.guidance_proj_dim, 3, padding=1), nn.ReLU())
            if cfg.use_guidance
            else None
        )
        self.text_guidance_proj = nn.Sequential(nn.Linear(cfg.text_dim, cfg.text_guidance_proj_dim), nn.ReLU())
        self.layers = nn.ModuleList(FusionLayer(cfg) for _ in range(cfg.num_layers))

    def cost_volume(self, visual: Tensor, text: Tensor) -> Tensor:
        """Cosine similarity of every location with every template: (B, N, h, w)."""
        v = F.normalize(self.visual_proj(visual), dim=1)
        t = text if self.text_proj is None else self.text_proj(text)
        return torch.einsum("bchw,bnc->bnhw", v, F.normalize(t, dim=-1))

    def forward(self, visual: Tensor, text: Tensor, guidance: Tensor | None) -> Tensor:
        if text.ndim != 3 or text.shape[1] != self.cfg.num_templates or text.shape[2] != self.cfg.text_dim:
            raise OryonInputError(
                f"text features must be (B, {self.cfg.num_templates}, {self.cfg.text_dim}), got {tuple(text.shape)}"
            )
        if visual.shape[1] != self.cfg.visual_dim:
            raise OryonInputError(f"visual features must have {self.cfg.visual_dim} channels, got {visual.shape[1]}")
        x = self.cost_embed(self.cost_volume(visual, text)).permute(0, 2, 3, 1)  # (B, h, w, hidden)
        g = None if self.guidance_proj is None else self.guidance_proj(guidance).permute(0, 2, 3, 1)
        # one class (the object): the templates' embeddings are averaged, then normalised (as the authors)
        t = self.text_guidance_proj(F.normalize(text.mean(1), dim=-1))
        for layer in self.layers:
            x = layer(x, g, t)
        return x.permute(0, 3, 1, 2).contiguous()
