"""AffordanceNet: ResNet-18-style encoder (from scratch), U-Net decoder conditioned on language in its
first three blocks (LingUNet-style), a per-pixel logit head and a Gaussian depth head (the HULC++ paper, Mees et al.),
by default one that reads the depth off the object's pixel (optionally with the instruction) rather than off the
bottleneck.

No torchvision: the small conv nets are written here.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from hulc2_app.affordance.config import PIXEL_HEADS, AffordanceConfig

DEPTH_WORDS = 16  # the instruction's share of the pixel-language depth head's input


class BasicBlock(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.down = None
        if stride != 1 or cin != cout:
            self.down = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = F.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return F.relu(out + (x if self.down is None else self.down(x)))


class ResNet18Encoder(nn.Module):
    """ResNet-18 layout (width w: w, w, 2w, 4w, 8w channels); returns the stem and the four stages."""

    def __init__(self, width: int = 64) -> None:
        super().__init__()
        w = width
        self.channels = (w, w, 2 * w, 4 * w, 8 * w)
        self.stem = nn.Sequential(nn.Conv2d(3, w, 7, 2, 3, bias=False), nn.BatchNorm2d(w), nn.ReLU(inplace=True))
        self.pool = nn.MaxPool2d(3, 2, 1)
        self.layers = nn.ModuleList([
            nn.Sequential(BasicBlock(w, w), BasicBlock(w, w)),
            nn.Sequential(BasicBlock(w, 2 * w, 2), BasicBlock(2 * w, 2 * w)),
            nn.Sequential(BasicBlock(2 * w, 4 * w, 2), BasicBlock(4 * w, 4 * w)),
            nn.Sequential(BasicBlock(4 * w, 8 * w, 2), BasicBlock(8 * w, 8 * w)),
        ])

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        stem = self.stem(x)  # 64 @ H/2
        out = [stem]
        h = self.pool(stem)
        for layer in self.layers:  # 64 @ H/4, 128 @ H/8, 256 @ H/16, 512 @ H/32
            h = layer(h)
            out.append(h)
        return out


class UpBlock(nn.Module):
    """Upsample, concatenate the skip, two conv3x3 + BN + ReLU."""

    def __init__(self, cin: int, cskip: int, cout: int) -> None:
        super().__init__()
        self.convs = nn.Sequential(
            nn.Conv2d(cin + cskip, cout, 3, 1, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
            nn.Conv2d(cout, cout, 3, 1, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
        )

    def forward(self, x: torch.Tensor, skip: torch.Tensor | None) -> torch.Tensor:
        size = skip.shape[-2:] if skip is not None else (x.shape[-2] * 2, x.shape[-1] * 2)
        x = F.interpolate(x, size=size, mode="bilinear", align_corners=False)
        if skip is not None:
            x = torch.cat([x, skip], dim=1)
        return self.convs(x)


class AffordanceNet(nn.Module):
    """(image B,3,H,W in [0,1], language B,384) -> (logits B,H,W, depth mu B, depth log sigma B)."""

    MEAN = (0.485, 0.456, 0.406)  # ImageNet normalisation, as the reference
    STD = (0.229, 0.224, 0.225)

    def __init__(self, config: AffordanceConfig = AffordanceConfig()) -> None:
        super().__init__()
        self.config = config
        self.encoder = ResNet18Encoder(config.width)
        self.language = nn.Linear(config.language_dim, config.language_hidden)
        c = self.encoder.channels
        skips = (c[3], c[2], c[1], c[0], 0)  # layer3, layer2, layer1, stem, none (full resolution)
        cin = c[4]
        self.up = nn.ModuleList()
        for cout, cskip in zip(config.decoder_channels, skips, strict=True):
            self.up.append(UpBlock(cin, cskip, cout))
            cin = cout
        self.film = nn.ModuleList(
            [nn.Linear(config.language_hidden, c) for c in config.decoder_channels[: config.conditioned_blocks]])
        self.head = nn.Conv2d(cin, 1, 3, 1, 1)
        if config.depth_head in PIXEL_HEADS:
            words = DEPTH_WORDS if config.depth_head == "pixel-language" else 0
            # the instruction in a few numbers: a release above a block and a grasp of it lie at nearly one pixel.
            # Read off the sentence embedding, where another wording of a task lies near its training ones
            # (language check), not off the projection the decoder is conditioned on
            self.depth_words = nn.Linear(config.language_dim, words) if words else None
            self.depth_at = nn.Sequential(nn.Linear(2 + 4 * config.depth_octaves + words, config.depth_hidden),
                                          nn.ReLU(inplace=True), nn.Linear(config.depth_hidden, 2))
        else:
            bottleneck = c[4] * (config.image_size // 32) ** 2
            self.depth1 = nn.Linear(bottleneck + config.language_hidden, config.depth_hidden)
            self.depth2 = nn.Linear(config.depth_hidden + config.language_hidden, 2)
        self.register_buffer("mean", torch.tensor(self.MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(self.STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, image: torch.Tensor, language: torch.Tensor, where: torch.Tensor | None = None
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.decode(self.encode(image), language, where)

    def encode(self, image: torch.Tensor) -> list[torch.Tensor]:
        """The image features (stem and four stages); they do not depend on the instruction."""
        return self.encoder((image - self.mean) / self.std)

    def decode(self, features: list[torch.Tensor], language: torch.Tensor, where: torch.Tensor | None = None
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(logits, depth mu, depth log sigma) for encoded images and instruction embeddings. The pixel
        heads give the depth at `where` (B, 2: pixel (u, v) of the model's image, continuous, a pixel's
        centre at +0.5), by default at the heatmap's argmax; the reference head ignores `where`."""
        stem, l1, l2, l3, l4 = features
        lang = F.relu(self.language(language))
        x = l4
        for i, (block, skip) in enumerate(zip(self.up, (l3, l2, l1, stem, None), strict=True)):
            x = block(x, skip)
            if i < len(self.film):  # language multiplies the features, tiled over H x W
                x = x * self.film[i](lang)[:, :, None, None]
        logits = self.head(x).squeeze(1)
        if self.config.depth_head in PIXEL_HEADS:
            size = logits.shape[-1]
            if where is None:
                flat = logits.detach().flatten(1).argmax(dim=1)
                where = torch.stack([flat % size, flat // size], dim=1) + 0.5
            code = pixel_code(where.to(lang.dtype) / size, self.config.depth_octaves)
            if self.depth_words is not None:
                code = torch.cat([code, self.depth_words(language)], dim=1)
            mu, log_sigma = self.depth_at(code).unbind(1)
        else:
            h = F.relu(self.depth1(torch.cat([l4.flatten(1), lang], dim=1)))
            mu, log_sigma = self.depth2(torch.cat([h, lang], dim=1)).unbind(dim=1)
        return logits, mu, log_sigma.clamp(-6.0, 3.0)


def pixel_code(where: torch.Tensor, octaves: int) -> torch.Tensor:
    """(B, 2) image positions in [0, 1] -> (B, 2 + 4 octaves): the position in [-1, 1] and its sines and
    cosines at 1, 2, 4, ... cycles. A plain MLP on two numbers learns a smooth depth map slowly and
    blurs its steps (a drawer's edge); the frequencies let it fit them (README, Affordances)."""
    c = where * 2.0 - 1.0
    angles = (c[:, :, None] * (torch.pi * 2.0 ** torch.arange(octaves, dtype=c.dtype, device=c.device))).flatten(1)
    return torch.cat([c, torch.sin(angles), torch.cos(angles)], dim=1)


def affordance_loss(logits: torch.Tensor, mu: torch.Tensor, log_sigma: torch.Tensor, target_uv: torch.Tensor,
                    target_depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """0.1 x softmax cross-entropy at the label pixel + 0.9 x Gaussian NLL of the (normalised) depth."""
    b, h, w = logits.shape
    u = target_uv[:, 0].long().clamp(0, w - 1)
    v = target_uv[:, 1].long().clamp(0, h - 1)
    heat = F.cross_entropy(logits.reshape(b, -1), v * w + u)
    depth = F.gaussian_nll_loss(mu, target_depth, torch.exp(2 * log_sigma))
    return 0.1 * heat + 0.9 * depth, heat, depth


def counterfactual_loss(logits: torch.Tensor, other_logits: torch.Tensor, target_uv: torch.Tensor) -> torch.Tensor:
    """At the label pixel, the instruction must be likelier than the same one naming another object
    (counterfactual.py): a two-way softmax over the two heatmaps' log-probabilities there (bounded,
    unlike pushing mass to zero). It teaches that the words decide the target, not the arm's place."""
    b, h, w = logits.shape
    index = (target_uv[:, 1].long().clamp(0, h - 1) * w + target_uv[:, 0].long().clamp(0, w - 1))[:, None]
    own = torch.log_softmax(logits.reshape(b, -1), dim=1).gather(1, index)
    other = torch.log_softmax(other_logits.reshape(b, -1), dim=1).gather(1, index)
    return F.softplus(other - own).mean()
