"""OryonModel: frozen encoders -> text-visual fusion -> decoder, for an anchor / query pair and a prompt."""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from oryon.errors import OryonInputError
from oryon.model.decoder import Decoder, DecoderConfig
from oryon.model.encoders import EncodedImage, EncoderConfig, ImageEncoder, TextEncoder
from oryon.model.fusion import FusionConfig, TextVisualFusion


@dataclass
class ModelConfig:
    """The whole architecture; defaults are the paper's (see ``configs/paper.json``)."""

    name: str = "paper"
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    decoder: DecoderConfig = field(default_factory=DecoderConfig)

    @property
    def grid(self) -> int:
        """Side of the encoder feature grid (24 for both presets)."""
        return self.encoder.image_size // self.encoder.stride

    @property
    def output_size(self) -> int:
        """Side of the output feature map (192 by default, 96 without the extra upsampling)."""
        return self.grid * self.decoder.upscale


ENCODER_DTYPES = ("auto", "bf16", "fp32")


def bf16_supported(device: torch.device) -> bool:
    """Whether ``device`` runs bfloat16 natively (CUDA with bf16, or a CPU with AVX512-BF16 / AMX);
    elsewhere bf16 is emulated and slower than fp32 (measured: 6x slower on an AVX2-only CPU)."""
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if device.type == "cpu":
        return torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported()
    return False


def resolve_encoder_dtype(setting: str, device: torch.device,
                          encoder_kind: str) -> tuple[torch.dtype | None, torch.dtype | None]:
    """The autocast dtypes (image encoder, text encoder) of the frozen encoders for an ``encoder_dtype``
    setting; None = fp32.

    "auto", where the device runs bf16 natively (else fp32): both paper encoders (CLIP ViT-L + Swin-B,
    most of the time per pair) in bf16; for lite, only the text encoder (MiniLM on 80 templates, 3x
    faster; the same masks on the validation split), since EfficientNet-Lite's features move the masks
    in bf16 (validation joint mIoU 68.7 -> 68.1).
    """
    if setting not in ENCODER_DTYPES:
        raise OryonInputError(f"encoder_dtype must be one of {', '.join(ENCODER_DTYPES)}, got {setting!r}")
    if setting == "fp32":
        return None, None
    if setting == "bf16":
        if device.type not in ("cpu", "cuda") or (device.type == "cuda" and not bf16_supported(device)):
            raise OryonInputError(f"encoder_dtype=bf16: {device} does not support bfloat16")
        return torch.bfloat16, torch.bfloat16
    if not bf16_supported(device):
        return None, None
    return (torch.bfloat16 if encoder_kind == "clip_swin" else None), torch.bfloat16


def pixels_to_grid(uv: np.ndarray | Tensor, image_hw: tuple[int, int], grid_hw: tuple[int, int]):
    """Pixel coordinates (u, v) of an (H, W) image -> coordinates on an (h, w) grid over the same image.

    Pixel centres are at integers on both: ``u_g = (u + 0.5) * w / W - 0.5``.
    """
    scale = uv.new_tensor if torch.is_tensor(uv) else np.asarray
    s = scale([grid_hw[1] / image_hw[1], grid_hw[0] / image_hw[0]])
    return (uv + 0.5) * s - 0.5


def grid_to_pixels(uv: np.ndarray | Tensor, grid_hw: tuple[int, int], image_hw: tuple[int, int]):
    """Inverse of ``pixels_to_grid``."""
    return pixels_to_grid(uv, grid_hw, image_hw)


class OryonModel(nn.Module):
    """Dense matching features and object masks for an (anchor, query) pair described by a prompt.

    Only ``fusion`` and ``decoder`` are trainable; the encoders may be ``None`` when the model is fed
    cached encoder outputs through ``forward_features``.
    """

    def __init__(self, cfg: ModelConfig, image_encoder: ImageEncoder | None = None, text_encoder: TextEncoder | None = None):
        super().__init__()
        self.cfg = cfg
        f, d = cfg.fusion, cfg.decoder
        if d.in_dim != f.hidden_dim:
            raise OryonInputError(f"decoder in_dim {d.in_dim} != fusion hidden_dim {f.hidden_dim}")
        if image_encoder is not None:
            got = (image_encoder.visual_dim, image_encoder.guidance_dims[0], *image_encoder.guidance_dims[1:])
            want = (f.visual_dim, f.guidance_dim, *d.guidance_dims)
            if got[: len(want)] != want:
                raise OryonInputError(f"image encoder dims {got} do not match the config {want}")
        if text_encoder is not None and text_encoder.dim != f.text_dim:
            raise OryonInputError(f"text encoder dim {text_encoder.dim} != fusion text_dim {f.text_dim}")
        self.image_encoder = image_encoder
        self.text_encoder = text_encoder
        self.fusion = TextVisualFusion(f)
        self.decoder = Decoder(d)
        self.encoder_autocast: tuple[torch.dtype | None, torch.dtype | None] = (None, None)  # (image, text)

    def set_encoder_dtype(self, setting: str) -> tuple[torch.dtype | None, torch.dtype | None]:
        """Run the frozen encoders under autocast ("bf16"), in fp32 ("fp32"), or as "auto" decides
        (``resolve_encoder_dtype``) for the device the model is on now; returns the (image, text) autocast
        dtypes (None = fp32). Fusion and decoder stay fp32."""
        device = next(self.parameters()).device
        self.encoder_autocast = resolve_encoder_dtype(setting, device, self.cfg.encoder.kind)
        return self.encoder_autocast

    def _encoder_precision(self, dtype: torch.dtype | None):
        if dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(next(self.parameters()).device.type, dtype=dtype)

    # --------------------------------------------------------------- parameters
    def trainable_modules(self) -> dict[str, nn.Module]:
        return {"fusion": self.fusion, "decoder": self.decoder}

    def trainable_parameters(self) -> list[nn.Parameter]:
        return [p for m in self.trainable_modules().values() for p in m.parameters()]

    def trainable_state_dict(self) -> dict[str, Tensor]:
        """State of fusion + decoder with keys ``fusion.*`` / ``decoder.*``."""
        return {f"{n}.{k}": v for n, m in self.trainable_modules().items() for k, v in m.state_dict().items()}

    def num_trainable_parameters(self) -> int:
        return sum(p.numel() for p in self.trainable_parameters())

    # --------------------------------------------------------------- encoders
    def encode_images(self, images: Tensor) -> EncodedImage:
        """Images (B, 3, H, W) float 0..1 -> frozen encoder outputs."""
        if self.image_encoder is None:
            raise OryonInputError("this model was built without encoders (load_encoders=False)")
        with self._encoder_precision(self.encoder_autocast[0]):
            return self.image_encoder(images).to(dtype=torch.float32)

    def encode_text(self, prompts: list[str]) -> Tensor:
        """Prompts (B) -> (B, N_templates, Dt)."""
        if self.text_encoder is None:
            raise OryonInputError("this model was built without encoders (load_encoders=False)")
        with self._encoder_precision(self.encoder_autocast[1]):
            return self.text_encoder(prompts).float()

    # --------------------------------------------------------------- forward
    def forward(self, images_a: Tensor, images_q: Tensor, prompts: list[str]) -> dict[str, Tensor]:
        """Images (B, 3, H, W) float 0..1 and B prompts -> see ``forward_features``."""
        if images_a.shape[0] != images_q.shape[0] or len(prompts) != images_a.shape[0]:
            raise OryonInputError("images_a, images_q and prompts need the same batch size")
        text = self.encode_text(prompts)
        if images_a.shape == images_q.shape:  # one encoder pass serves both views
            return self._head(self.encode_images(torch.cat([images_a, images_q])), torch.cat([text, text]),
                              images_a.shape[0])
        return self.forward_features(self.encode_images(images_a), self.encode_images(images_q), text)

    def forward_features(self, enc_a: EncodedImage, enc_q: EncodedImage, text_feats: Tensor) -> dict[str, Tensor]:
        """Encoder outputs of A and Q (batch B) and text (B, N, Dt) ->

        feats_a, feats_q: (B, F, S, S) L2-normalised along F (F = 32, S = 192 by default);
        mask_logits_a, mask_logits_q: (B, 1, S, S).
        """
        b = enc_a.visual.shape[0]
        enc = EncodedImage(
            torch.cat([enc_a.visual, enc_q.visual]), [torch.cat([ga, gq]) for ga, gq in zip(enc_a.guidance, enc_q.guidance)]
        )
        return self._head(enc, torch.cat([text_feats, text_feats]), b)

    def _head(self, enc: EncodedImage, text: Tensor, b: int) -> dict[str, Tensor]:
        # A and Q share weights: run them as one batch of 2B
        dtype = self.fusion.visual_proj.weight.dtype
        enc = enc.to(dtype=dtype)
        x = self.fusion(enc.visual, text.to(dtype), enc.guidance[0])
        feats, logits = self.decoder(x, enc.guidance[1:])
        feats = F.normalize(feats, dim=1)
        return {"feats_a": feats[:b], "feats_q": feats[b:], "mask_logits_a": logits[:b], "mask_logits_q": logits[b:]}
