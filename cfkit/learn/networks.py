"""The networks of Table I's alternatives, beside the FCN of `cfkit.learn.model`, and the one function that builds
a run's network from its `config.json` (`build_network`).

Every network takes `[B, 1, H, W]` grayscale in [0, 1]. A map network (`predicts = "maps"`: the FCN, AE-P's,
CLIP's) returns `[B, 2, H/8, W/8]` logits like the FCN (channel 1, the LED map, is a constant 0 where a network has
none: LED probability 0.5), so the decoders, eval and viz read them alike; Frontnet (`predicts = "point"`) returns
`[B, 2]`, the drone's `(u, v)` as a fraction of the input's width and height (`point_to_pixels`).

- `Frontnet` (Bonato et al. 2023; the reference repository's `model.py:Frontnet`): a 5x5 convolution with stride 2,
  max-pooling, three blocks of two 3x3 convolutions (32, 64, 128 channels, each block with stride 2), dropout and
  one fully connected layer; 304 k parameters at 160x96 with a 4-value output, here 2 values: `(u, v)`.
- `Autoencoder` (AE-P, the paper's section IV-C): an encoder of four convolution blocks (4, 8, 16, 32 channels)
  with 2x max-pooling between them and a fully connected bottleneck (512 or 1024), a decoder symmetrical to it
  with 2x bilinear upsampling, and a position head on the bottleneck: a fully connected layer onto a 32-channel
  grid at half the output's resolution, a convolution block of 32, 2x bilinear upsampling and a 1-channel
  convolution.
- `ClipNetwork` (CLIP-16 / CLIP-512): a frozen CLIP image encoder (`transformers`' `CLIPVisionModelWithProjection`,
  loaded from a local folder) and a head of two fully connected blocks (16 or 512, then the output grid).
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn

from cfkit.errors import ConfigError, InputError
from cfkit.learn.model import STRIDE, LedPretextFCN

OWN_NETWORKS = ("aep", "frontnet", "clip")  # strategies with a network of their own (`ednn` trains the FCN)
FRONTNET_STRIDE = 32  # input pixels per cell of Frontnet's last feature map
# OpenAI CLIP's pixel normalisation, used where the weights folder has no preprocessor_config.json.
CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)
CLIP_DOWNLOAD = ("download the Hugging Face folder openai/clip-vit-base-patch32 (config.json, model.safetensors, "
                 "preprocessor_config.json) where the internet is reachable, e.g. `huggingface-cli download "
                 "openai/clip-vit-base-patch32 --local-dir weights/clip-vit-b32`, and give --encoder-weights FOLDER")


def _block(cin: int, cout: int, kernel: int = 3, stride: int = 1) -> list[nn.Module]:
    return [nn.Conv2d(cin, cout, kernel, stride, padding=kernel // 2, bias=False), nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True)]


def _no_led(position: torch.Tensor) -> torch.Tensor:
    """`[B, 1, h, w]` position logits as a map network's `[B, 2, h, w]`, the LED channel at 0 (probability 0.5)."""
    return torch.cat([position, torch.zeros_like(position)], dim=1)


class Frontnet(nn.Module):
    """Direct regression of the drone's image position (`predicts = "point"`)."""

    predicts = "point"

    def __init__(self, height: int, width: int, channels: int = 32):
        super().__init__()
        check_frontnet_size(height, width)
        c = channels
        self.features = nn.Sequential(
            *_block(1, c, kernel=5, stride=2), nn.MaxPool2d(2),
            *_block(c, c, stride=2), *_block(c, c),
            *_block(c, 2 * c, stride=2), *_block(2 * c, 2 * c),
            *_block(2 * c, 4 * c, stride=2), *_block(4 * c, 4 * c),
        )
        self.dropout = nn.Dropout()
        self.fc = nn.Linear(4 * c * (height // FRONTNET_STRIDE) * (width // FRONTNET_STRIDE), 2)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """`[B, 2]`: `(u, v)` as fractions of the input's width and height."""
        return self.fc(self.dropout(self.features(image).flatten(1)))


def check_frontnet_size(height: int, width: int) -> None:
    """Frontnet needs sides divisible by 32; raises ConfigError otherwise."""
    if height % FRONTNET_STRIDE or width % FRONTNET_STRIDE:
        raise ConfigError(f"frontnet takes images whose sides are multiples of {FRONTNET_STRIDE} px, got "
                          f"{width}x{height}")


def point_to_pixels(point: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Frontnet's `[B, 2]` output in input pixels (OpenCV pixel centres)."""
    return point * point.new_tensor([width, height]) - 0.5


def pixels_to_point(u: torch.Tensor, v: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Frontnet's regression target `[B, 2]` for positions in input pixels."""
    return torch.stack([(u + 0.5) / width, (v + 0.5) / height], dim=1)


class Autoencoder(nn.Module):
    """AE-P: the autoencoder (`reconstruct`) and its position network (`forward`, `predicts = "maps"`)."""

    predicts = "maps"

    def __init__(self, height: int, width: int, bottleneck: int = 512):
        super().__init__()
        h, w = height // STRIDE, width // STRIDE
        self.grid = (h, w)
        self.encoder = nn.Sequential(*_block(1, 4), nn.MaxPool2d(2), *_block(4, 8), nn.MaxPool2d(2),
                                     *_block(8, 16), nn.MaxPool2d(2), *_block(16, 32), nn.Flatten(),
                                     nn.Linear(32 * h * w, bottleneck), nn.ReLU(inplace=True))
        self.unflatten = nn.Sequential(nn.Linear(bottleneck, 32 * h * w), nn.ReLU(inplace=True),
                                       nn.Unflatten(1, (32, h, w)))
        up = nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False)
        self.decoder = nn.Sequential(*_block(32, 16), up, *_block(16, 8), up, *_block(8, 4), up,
                                     nn.Conv2d(4, 1, 3, padding=1), nn.Sigmoid())
        half = (-(-h // 2), -(-w // 2))
        self.position_head = nn.Sequential(
            nn.Linear(bottleneck, 32 * half[0] * half[1]), nn.ReLU(inplace=True), nn.Unflatten(1, (32, *half)),
            *_block(32, 32), nn.Upsample(size=(h, w), mode="bilinear", align_corners=False),
            nn.Conv2d(32, 1, 3, padding=1))

    def init_position_prior(self, probability: float) -> None:
        """Start the position map at `probability` everywhere (as `LedPretextFCN.init_position_prior`)."""
        with torch.no_grad():
            self.position_head[-1].bias.fill_(float(torch.logit(torch.tensor(probability))))

    def reconstruct(self, image: torch.Tensor) -> torch.Tensor:
        """The image through the bottleneck and back, `[B, 1, H, W]` in [0, 1]."""
        return self.decoder(self.unflatten(self.encoder(image)))

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """Position logits from the bottleneck, as a map network's `[B, 2, H/8, W/8]`."""
        return _no_led(self.position_head(self.encoder(image)))


class ClipNetwork(nn.Module):
    """A head on a frozen CLIP image encoder (`predicts = "maps"`).

    `state_dict()` holds the head alone: the encoder is the weights folder's, loaded again with the run.
    """

    predicts = "maps"

    def __init__(self, encoder_weights: str | Path, height: int, width: int, hidden: int = 16):
        super().__init__()
        encoder, self.image_side, mean, std = load_clip_encoder(encoder_weights)
        object.__setattr__(self, "encoder", encoder)  # not a submodule: frozen, and not in the run's weights
        self.register_buffer("mean", torch.tensor(mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(std).view(1, 3, 1, 1), persistent=False)
        self.grid = (height // STRIDE, width // STRIDE)
        features = encoder.config.projection_dim
        self.head = nn.Sequential(nn.BatchNorm1d(features), nn.Linear(features, hidden), nn.BatchNorm1d(hidden),
                                  nn.ReLU(inplace=True), nn.Linear(hidden, self.grid[0] * self.grid[1]),
                                  nn.BatchNorm1d(self.grid[0] * self.grid[1]))

    def init_position_prior(self, probability: float) -> None:
        """Start the position map at `probability` everywhere (the last batch norm's shift)."""
        with torch.no_grad():
            self.head[-1].bias.fill_(float(torch.logit(torch.tensor(probability))))

    def _apply(self, fn, recurse=True):  # `.to(device)` moves the encoder too
        self.encoder._apply(fn)
        return super()._apply(fn, recurse)

    @torch.no_grad()
    def features(self, image: torch.Tensor) -> torch.Tensor:
        """The encoder's image embeddings `[B, D]` of grayscale frames `[B, 1, H, W]` in [0, 1]."""
        x = F.interpolate(image.float(), size=(self.image_side, self.image_side), mode="bicubic",
                          align_corners=False).clamp(0, 1)
        x = (x.expand(-1, 3, -1, -1) - self.mean) / self.std
        return self.encoder(pixel_values=x).image_embeds.float()

    def from_features(self, features: torch.Tensor) -> torch.Tensor:
        """Position logits `[B, 2, h, w]` of embeddings `[B, D]`."""
        return _no_led(self.head(features).view(-1, 1, *self.grid))

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.from_features(self.features(image))


def load_clip_encoder(folder: str | Path) -> tuple[nn.Module, int, tuple, tuple]:
    """A frozen CLIP image encoder from a local Hugging Face folder: the model, its input side and the pixel
    normalisation (the folder's `preprocessor_config.json`, else OpenAI's).

    Raises:
        ConfigError: no folder given, or `transformers` missing.
        InputError: the folder does not hold a CLIP vision model.
    """
    if not folder:
        raise ConfigError(f"clip needs a local CLIP image encoder: {CLIP_DOWNLOAD}")
    folder = Path(folder)
    if not (folder / "config.json").is_file():
        raise InputError(folder, f"not a CLIP weights folder (no config.json): {CLIP_DOWNLOAD}")
    try:
        from transformers import CLIPVisionModelWithProjection
        from transformers.utils import logging as transformers_logging
    except ImportError as exc:
        raise ConfigError("clip needs the transformers package: pip install 'cfkit[clip]'") from exc
    transformers_logging.set_verbosity_error()  # its load report lists the text tower's skipped weights
    transformers_logging.disable_progress_bar()
    try:
        encoder = CLIPVisionModelWithProjection.from_pretrained(folder, local_files_only=True)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(folder, f"cannot load a CLIP vision model ({exc.__class__.__name__}: {exc!s:.100})") from exc
    encoder.eval().requires_grad_(False)
    mean, std = CLIP_MEAN, CLIP_STD
    preprocessor = folder / "preprocessor_config.json"
    if preprocessor.is_file():
        settings = json.loads(preprocessor.read_text())
        mean, std = tuple(settings.get("image_mean", mean)), tuple(settings.get("image_std", std))
    return encoder, int(encoder.config.image_size), mean, std


def build_network(train: dict, image_size: tuple[int, int] | list[int]) -> nn.Module:
    """The network a run trains, from its `config.json` `train` entry and image size (not yet trained)."""
    height, width = image_size
    strategy = train.get("strategy", "ledp")
    if strategy == "frontnet":
        return Frontnet(height, width)
    if strategy == "aep":
        return Autoencoder(height, width, int(train.get("bottleneck", 512)))
    if strategy == "clip":
        return ClipNetwork(train.get("encoder_weights"), height, width, int(train.get("head_width", 16)))
    return LedPretextFCN(train.get("variant", "reference"))


def predicts_points(model: nn.Module) -> bool:
    """Whether a network regresses a point (Frontnet) rather than producing maps."""
    return getattr(model, "predicts", "maps") == "point"
