"""Remake the MiniLM embeddings of the ImageNet class names that class grounding ships with.

    .venv/bin/python scripts/make_class_embeddings.py

Reads src/oryon/model/imagenet_classes.txt (synset, WordNet lemmas; the 1000 classes in the order of
the EfficientNet-Lite0 classifier's outputs) and writes imagenet_class_embeddings.safetensors beside
it: (1000, 384) float16 embeddings of "a photo of a <lemmas>" (`oryon.model.grounding`).
"""
from __future__ import annotations

import torch

from oryon.io import save_safetensors
from oryon.model.encoders import MiniLMTextEncoder
from oryon.model.grounding import CLASS_EMBEDDINGS_FILE, CLASS_TEMPLATE, imagenet_class_names


def main() -> None:
    encoder = MiniLMTextEncoder(num_templates=1)
    sentences = [CLASS_TEMPLATE.format(name) for name in imagenet_class_names()]
    with torch.no_grad():
        embeddings = torch.cat([encoder.encode_sentences(sentences[i:i + 100]) for i in range(0, len(sentences), 100)])
    save_safetensors(CLASS_EMBEDDINGS_FILE, {"embeddings": embeddings.half()}, {"template": CLASS_TEMPLATE})
    print(f"wrote {CLASS_EMBEDDINGS_FILE} {tuple(embeddings.shape)}")


if __name__ == "__main__":
    main()
