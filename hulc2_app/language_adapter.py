"""A linear map on sentence embeddings, fitted to the catalog's training wordings, that the models read through.

all-MiniLM-L6-v2 weighs nouns over the small words that tell sibling tasks apart: "the block in the drawer" and
"the block on top of the drawer" have cosine ~0.98, "turn the lamp on" and "... off" ~0.95, so a new wording
often lies nearer to a sibling's training wordings than to its own task's (`language check`: 88% of the held-out
wordings on their task with MiniLM alone). A 384 x 384 map, started at the identity, fitted by a supervised
contrastive loss (a task's training wordings together, other tasks' apart) with a pull back to the identity,
re-weights those directions and keeps the rest of the encoder's space: unseen verbs and objects still land by
MiniLM's similarity. It is fitted on the training wordings only (never a held-out one), in seconds, and ships as
`language_adapter.npz` beside this module with the base encoder's name and a fingerprint of the wordings it was
fitted to; `hulc2-app language fit` refits it after the catalog's wordings change (a test checks they match).
"""

from __future__ import annotations

import hashlib
import json
import zipfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hulc2_app.errors import Hulc2Error

ADAPTER_PATH = Path(__file__).with_name("language_adapter.npz")
FORMAT_VERSION = 1


class AdapterError(Hulc2Error, ValueError):
    """The adapter file is missing, damaged or made for another encoder; the message says what to do."""


@dataclass(frozen=True)
class AdapterConfig:
    """How the map is fitted (the defaults made the shipped file; see docs/experiments.md)."""

    steps: int = 300
    lr: float = 1e-3
    temperature: float = 0.1  # of the contrastive softmax over cosines
    identity_weight: float = 1e-3  # pull of the map back to the identity (squared Frobenius distance)
    seed: int = 0


@dataclass(frozen=True)
class Adapter:
    """The fitted map and what it was fitted for."""

    matrix: np.ndarray  # (dim, dim) float32; embeddings are multiplied from the left and renormalised
    base: str  # the sentence encoder whose embeddings it maps
    fingerprint: str  # of the task -> training wordings it was fitted to

    def apply(self, vectors: np.ndarray) -> np.ndarray:
        """L2-normalised embeddings mapped and renormalised (float32)."""
        mapped = vectors.astype(np.float32) @ self.matrix
        return (mapped / np.maximum(np.linalg.norm(mapped, axis=1, keepdims=True), 1e-12)).astype(np.float32)


def fingerprint(wordings: Mapping[str, Sequence[str]]) -> str:
    """A short hash of task -> training wordings, so a map fitted to other wordings is noticed."""
    text = json.dumps({task: list(texts) for task, texts in sorted(wordings.items())}, ensure_ascii=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def fit(embeddings: np.ndarray, labels: np.ndarray, config: AdapterConfig = AdapterConfig()) -> np.ndarray:
    """The (dim, dim) map that pulls each label's embeddings together and pushes other labels' apart."""
    import torch

    torch.manual_seed(config.seed)
    x = torch.as_tensor(np.asarray(embeddings, np.float32))
    y = torch.as_tensor(np.asarray(labels))
    identity = torch.eye(x.shape[1])
    matrix = torch.nn.Parameter(identity.clone())
    optimiser = torch.optim.Adam([matrix], lr=config.lr)
    same = (y[:, None] == y[None, :]).float()
    same.fill_diagonal_(0)
    keep = same.sum(1) > 0  # a label with one wording has nothing to be pulled to
    for _ in range(config.steps):
        z = torch.nn.functional.normalize(x @ matrix, dim=1)
        logits = (z @ z.T / config.temperature).fill_diagonal_(-1e9)
        log_p = logits.log_softmax(1)
        loss = (-(log_p * same).sum(1)[keep] / same.sum(1)[keep]).mean()
        loss = loss + config.identity_weight * ((matrix - identity) ** 2).sum()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    return matrix.detach().numpy().astype(np.float32)


def fit_wordings(wordings: Mapping[str, Sequence[str]], base: str, encode, config: AdapterConfig = AdapterConfig()
                 ) -> Adapter:
    """The adapter fitted to task -> training wordings, whose embeddings `encode` (the base encoder's) gives."""
    texts = [(i, text) for i, (_, group) in enumerate(sorted(wordings.items())) for text in group]
    if not texts:
        raise AdapterError("no wordings to fit the language adapter to")
    vectors = encode([text for _, text in texts])
    return Adapter(fit(vectors, np.array([i for i, _ in texts]), config), base, fingerprint(wordings))


def save(path: Path, adapter: Adapter) -> None:
    """Write the adapter atomically (a temporary file renamed over the old one)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as handle:
        np.savez(handle, matrix=adapter.matrix.astype(np.float32), base=np.array(adapter.base),
                 fingerprint=np.array(adapter.fingerprint), format_version=np.array(FORMAT_VERSION))
    tmp.replace(path)


def load(path: Path | None = None, base: str | None = None) -> Adapter:
    """The adapter in `path` (default: the shipped one), checked (format, a square finite matrix, and the base
    encoder when named)."""
    path = Path(path or ADAPTER_PATH)
    try:
        with np.load(path, allow_pickle=False) as data:
            version = int(data["format_version"])
            matrix = np.asarray(data["matrix"], np.float32)
            adapter = Adapter(matrix, str(data["base"]), str(data["fingerprint"]))
    except FileNotFoundError:
        raise AdapterError(f"no language adapter at {path}; run `hulc2-app language fit` to make it") from None
    except (OSError, EOFError, zipfile.BadZipFile, KeyError, ValueError, TypeError) as exc:
        raise AdapterError(f"the language adapter {path} cannot be read ({exc}); run `hulc2-app language fit` "
                           "to make it again") from None
    if version != FORMAT_VERSION:
        raise AdapterError(f"the language adapter {path} has format {version}, this version reads "
                           f"{FORMAT_VERSION}; run `hulc2-app language fit`")
    if matrix.ndim != 2 or matrix.shape[0] != matrix.shape[1] or not np.isfinite(matrix).all():
        raise AdapterError(f"the language adapter {path} holds no finite square matrix (shape {matrix.shape}); run "
                           "`hulc2-app language fit`")
    if base is not None and adapter.base != base:
        raise AdapterError(f"the language adapter {path} maps {adapter.base!r} embeddings, not {base!r}; run "
                           f"`hulc2-app language fit --encoder {base}`")
    return adapter
