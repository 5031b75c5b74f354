"""Training-free grounding of a prompt on object hypotheses: what an ImageNet classifier sees in each,
weighed by how close each ImageNet class name is to the prompt.

Our network grounds prompts well on the objects it was trained on and poorly on new ones (README,
masks section). The classifier head in the file of the lite image encoder (EfficientNet-Lite0,
`efficientnet-lite0-pytorch-model`) was trained on 1.2 M photos of 1000 classes, many of them household
objects, and MiniLM relates a prompt to class names it never saw paired with our objects ("small blue
teapot" ~ "teapot"). Neither was trained on our data, so the cue transfers to unseen objects as it is.

A hypothesis's score is sum_c p(c | crop) w_c, with p the classifier's softmax on a square crop around
the hypothesis (other pixels grey, so the neighbours do not vote) and w = softmax_c(cos(prompt,
"a photo of a <class>") / tau). The 1000 class names (`imagenet_classes.txt`, WordNet lemmas in the
classifier's output order) and their MiniLM embeddings (`imagenet_class_embeddings.safetensors`,
remade by `scripts/make_class_embeddings.py`) ship with the package: embedding them takes seconds.
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
import torch

from oryon.errors import OryonInputError

HERE = Path(__file__).parent
CLASS_NAMES_FILE = HERE / "imagenet_classes.txt"
CLASS_EMBEDDINGS_FILE = HERE / "imagenet_class_embeddings.safetensors"
CLASS_TEMPLATE = "a photo of a {}"
GREY = 128  # outside the hypothesis: 0 after the classifier's [-1, 1] normalisation


def imagenet_class_names() -> list[str]:
    """The 1000 ImageNet-1k class descriptions (comma-separated WordNet lemmas), in output order."""
    return [line.split("\t", 1)[1] for line in CLASS_NAMES_FILE.read_text().splitlines()]


def hypothesis_crop(rgb: np.ndarray, mask: np.ndarray, size: int, margin: float = 0.15) -> np.ndarray:
    """(size, size, 3) uint8 square crop of (H, W, 3) `rgb` around the (h, w) bool `mask` (the image's
    size, or a smaller one of the same aspect such as refinement's work resolution: it is scaled to the
    image), `margin` of its longer side on each side, grey outside the mask."""
    H, W = rgb.shape[:2]
    if mask.shape != (H, W):
        mask = cv2.resize(mask.astype(np.uint8), (W, H), interpolation=cv2.INTER_NEAREST) > 0
    ys, xs = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    if len(ys) == 0:
        return np.full((size, size, 3), GREY, np.uint8)
    y0, y1, x0, x1 = ys[0], ys[-1] + 1, xs[0], xs[-1] + 1
    cy, cx = (y0 + y1) / 2, (x0 + x1) / 2
    scale = size / (max(y1 - y0, x1 - x0) * (1 + 2 * margin))
    image = np.full_like(rgb, GREY)  # grey outside the mask's box without reading it
    image[y0:y1, x0:x1] = np.where(mask[y0:y1, x0:x1, None], rgb[y0:y1, x0:x1], np.uint8(GREY))
    M = np.float32([[scale, 0, size / 2 - cx * scale], [0, scale, size / 2 - cy * scale]])
    # bilinear both ways (warpAffine has no area filter): what the default's validation numbers used
    return cv2.warpAffine(image, M, (size, size), flags=cv2.INTER_LINEAR, borderValue=(GREY, GREY, GREY))


class ClassGrounding:
    """Scores (k,) of k object hypotheses of a view for a prompt (see the module doc).

    encode_text: sentences -> (N, D) L2-normalised embeddings, the space of the shipped class embeddings
        (MiniLM: the lite text encoder's `encode_sentences`).
    crop_px: side of the classifier's input crops; tau: temperature of the class weights.
    """

    def __init__(self, encode_text, crop_px: int = 128, tau: float = 0.2, device: str = "cpu"):
        from safetensors.torch import load_file

        from oryon.model.efficientnet_lite import EfficientNetLite0Classifier
        from oryon.model.encoders import lite_backbone_file
        from oryon.model.weight_files import load_state_dict_file

        self.encode_text, self.crop_px, self.tau, self.device = encode_text, crop_px, tau, device
        self.classifier = EfficientNetLite0Classifier()
        self.classifier.load_packaged_weights(load_state_dict_file(lite_backbone_file()))
        self.classifier.eval().to(device)
        self.class_embeddings = load_file(str(CLASS_EMBEDDINGS_FILE))["embeddings"].float().to(device)
        if self.class_embeddings.shape[0] != len(imagenet_class_names()):
            raise OryonInputError(f"{CLASS_EMBEDDINGS_FILE.name} does not match {CLASS_NAMES_FILE.name}")
        self.class_weights = lru_cache(maxsize=64)(self._class_weights)

    def configure(self, crop_px: int, tau: float) -> None:
        """Change the crop size and the temperature (the class weights are then made anew)."""
        if tau != self.tau:
            self.class_weights.cache_clear()
        self.crop_px, self.tau = crop_px, tau

    @torch.no_grad()
    def _class_weights(self, prompt: str) -> torch.Tensor:
        """(1000,) weights of the classes for `prompt`, summing to 1."""
        text = self.encode_text([prompt]).float().to(self.device)
        if text.shape[-1] != self.class_embeddings.shape[1]:
            raise OryonInputError(f"class grounding needs {self.class_embeddings.shape[1]}-d MiniLM text "
                                  f"embeddings, got {text.shape[-1]}-d")
        return torch.softmax(self.class_embeddings @ text[0] / self.tau, dim=0)

    @torch.no_grad()
    def class_probabilities(self, crops: np.ndarray) -> torch.Tensor:
        """(k, S, S, 3) uint8 crops -> (k, 1000) ImageNet class probabilities."""
        x = torch.from_numpy(np.ascontiguousarray(crops)).to(self.device).permute(0, 3, 1, 2).float()
        return torch.softmax(self.classifier(x / 127.5 - 1.0), dim=1)

    def __call__(self, rgb: np.ndarray, masks: list[np.ndarray], prompt: str) -> np.ndarray:
        """(k,) scores in [0, 1] of k (h, w) bool hypothesis masks on the (H, W, 3) uint8 image `rgb`; an
        empty mask scores 0."""
        scores = np.zeros(len(masks))
        filled = [i for i, m in enumerate(masks) if m.any()]
        if filled:
            crops = np.stack([hypothesis_crop(rgb, masks[i], self.crop_px) for i in filled])
            scores[filled] = (self.class_probabilities(crops) @ self.class_weights(prompt)).cpu().numpy()
        return scores
