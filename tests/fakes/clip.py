"""A CLIP weights folder as a download lays it out (Hugging Face `config.json` and `model.safetensors`), of a tiny
randomly initialised vision encoder: what `cfkit train --strategy clip --encoder-weights` reads, offline."""

from pathlib import Path


def save_tiny_clip(folder: Path) -> Path:
    """Write the tiny encoder into `folder` (seeded: the same weights every time) and return it."""
    import torch
    from transformers import CLIPVisionConfig, CLIPVisionModelWithProjection

    torch.manual_seed(0)
    CLIPVisionModelWithProjection(CLIPVisionConfig(
        hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=4, image_size=32,
        patch_size=8, projection_dim=16)).save_pretrained(folder)
    return folder
