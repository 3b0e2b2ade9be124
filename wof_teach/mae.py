"""A spherical masked autoencoder: every ray is a token, its position its direction's harmonics.

Chapter "Spherical MAE" (paper section "Transformer encoder: the icosphere MAE", appendix A.2).
Directions are unit vectors in the template's frame; rays are (R, S) normalised intensities
(raycast.normalize_hu with raycast.CT_WINDOW_HU), samples ordered outward from the seed.

Spherical harmonics, axis convention. `e3nn.o3.spherical_harmonics` takes y as its polar axis:
evaluated at (a, b, c) it returns the textbook real harmonics (polar axis z, azimuth from x,
Y_l^m with m = -l..l, no Condon-Shortley sign) of the direction whose textbook (x, y, z) is
(c, a, b). Put the other way: e3nn's (x, y, z) are the textbook's (y, z, x). `sph_harm` feeds
e3nn directions[..., (1, 2, 0)], so its columns are the textbook harmonics of the world direction
(polar axis world z); tests/test_mae.py checks this against scipy's closed form. With
normalization="component" each degree's 2l + 1 values square-sum to 2l + 1 (every component has
mean square 1 over the sphere, sqrt(4 pi) times the orthonormal textbook functions). Degree 0 is
a constant that says nothing about position, so degrees 1..8 are used (appendix A.2: "1 to 8").
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, NamedTuple

import torch
import torch.nn.functional as F
from e3nn import o3
from torch import Tensor, nn

from wof_teach import checkpoint

SH_DEGREES = tuple(range(1, 9))                  # appendix A.2: degrees 1 to 8
SH_NORMALIZATION = "component"                   # each component has mean square 1 on the sphere
N_SH = sum(2 * l + 1 for l in SH_DEGREES)        # 80 harmonics per direction
E3NN_FROM_TEXTBOOK = (1, 2, 0)                   # e3nn's (x, y, z) = the textbook's (y, z, x)
CHECKPOINT_FORMAT = checkpoint.FORMATS["mae"]
CHECKPOINT_DIR = Path(__file__).with_name("checkpoints")


@dataclass(frozen=True)
class MAEConfig:
    """The shape of a spherical MAE (appendix A.2). Attention width is heads * head_width."""

    name: str
    n_samples: int                 # S, samples per ray (raycast.SPHERE_SAMPLES)
    width: int                     # encoder token width
    depth: int                     # encoder blocks
    heads: int
    head_width: int
    decoder_width: int
    decoder_depth: int
    decoder_heads: int
    decoder_head_width: int
    mlp_ratio: int = 4             # MLP hidden width / token width


CONFIGS: dict[str, MAEConfig] = {
    # ViT-S encoder (21.4M) and the table's decoder: 4 blocks, width 64, 6 heads of width 64 (~0.5M)
    "paper": MAEConfig("paper", n_samples=256, width=384, depth=12, heads=6, head_width=64,
                       decoder_width=64, decoder_depth=4, decoder_heads=6, decoder_head_width=64),
    # 0.84M encoder + 0.13M decoder: pretrains on two CPU cores in minutes, a 3.9 MB checkpoint
    # (tools/make_mae_checkpoint.py); the decoder's 2 heads of 32 over every ray are most of a step
    "teach": MAEConfig("teach", n_samples=256, width=128, depth=4, heads=4, head_width=32,
                       decoder_width=64, decoder_depth=2, decoder_heads=2, decoder_head_width=32),
}


def get_config(name: str) -> MAEConfig:
    """The registered MAEConfig called `name` ("paper" or "teach")."""
    if name not in CONFIGS:
        raise ValueError(f"MAE config {name!r}: expected one of {sorted(CONFIGS)}")
    return CONFIGS[name]


def sph_harm(directions: Tensor) -> Tensor:
    """Real spherical harmonics of degrees 1..8 in the textbook convention (polar axis z).

    Args:
        directions: (..., 3) directions (normalised here), any frame; the polar axis is its z.

    Returns:
        (..., 80) harmonics, degree by degree, m = -l..l within a degree, "component" normalised.
    """
    return o3.spherical_harmonics(list(SH_DEGREES), directions[..., E3NN_FROM_TEXTBOOK],
                                  normalize=True, normalization=SH_NORMALIZATION)


# --- masking ---------------------------------------------------------------------------------

class Masking(NamedTuple):
    """Which tokens the encoder sees."""

    visible_ids: Tensor   # (B, K) token indices shown to the encoder, ascending
    hidden: Tensor        # (B, R) bool, True = withheld from the encoder (its ray is to be predicted)


def n_visible(n_tokens: int, mask_ratio: float) -> int:
    """Tokens kept: round((1 - mask_ratio) * R), halves up, at least 1.

    e.g. R = 2562: 0.95 keeps round(128.1) = 128 (2434 hidden); 0.98 keeps round(51.24) = 51.
    """
    if not 0.0 < mask_ratio < 1.0:
        raise ValueError(f"mask_ratio must be in (0, 1), got {mask_ratio}")
    return max(1, math.floor((1.0 - mask_ratio) * n_tokens + 0.5))


def random_masking(batch: int, n_tokens: int, mask_ratio: float, generator: torch.Generator,
                   device: torch.device | None = None) -> Masking:
    """An independent uniformly random visible set of n_visible(R, mask_ratio) tokens per sample.

    Each sample ranks its tokens by uniform noise and keeps the K lowest, e.g. noise
    (0.7, 0.1, 0.9, 0.4, 0.5) with K = 2 keeps tokens (1, 3). The noise is drawn on the CPU
    from `generator`, so a seed gives the same mask on any device.
    """
    k = n_visible(n_tokens, mask_ratio)
    noise = torch.rand(batch, n_tokens, generator=generator)                   # (B, R)
    visible_ids = noise.argsort(dim=1)[:, :k].sort(dim=1).values.to(device)    # (B, K)
    hidden = torch.ones(batch, n_tokens, dtype=torch.bool, device=device)
    hidden.scatter_(1, visible_ids, False)                                     # (B, R)
    return Masking(visible_ids, hidden)


def masked_mse(prediction: Tensor, target: Tensor, hidden: Tensor) -> Tensor:
    """Mean squared error over the samples of hidden rays only (visible rays count for nothing).

    Args:
        prediction: (B, R, S) reconstructed rays.
        target: (B, R, S) true rays, same units.
        hidden: (B, R) bool, True = the ray was withheld and is scored.
    """
    if not hidden.any():
        raise ValueError("hidden has no True entry: there is no withheld ray to score")
    err = (prediction - target).square().mean(dim=2)                           # (B, R)
    return err[hidden].mean()


# --- the transformer --------------------------------------------------------------------------

class Attention(nn.Module):
    """Multi-head self-attention whose inner width (heads * head_width) may differ from the token width.

    Shapes:
        x (B, N, C) -> (B, N, C).
    """

    def __init__(self, width: int, heads: int, head_width: int) -> None:
        super().__init__()
        self.heads, self.head_width = heads, head_width
        self.qkv = nn.Linear(width, 3 * heads * head_width)
        self.proj = nn.Linear(heads * head_width, width)

    def forward(self, x: Tensor) -> Tensor:
        b, n, _ = x.shape
        qkv = self.qkv(x).reshape(b, n, 3, self.heads, self.head_width)        # (B, N, 3, H, D)
        q, k, v = qkv.permute(2, 0, 3, 1, 4)                                     # 3 x (B, H, N, D)
        y = F.scaled_dot_product_attention(q, k, v)                              # (B, H, N, D)
        return self.proj(y.transpose(1, 2).reshape(b, n, -1))                    # (B, N, C)


class Block(nn.Module):
    """A pre-norm transformer block: x + attention(norm(x)), then x + MLP(norm(x)).

    Shapes:
        x (B, N, C) -> (B, N, C).
    """

    def __init__(self, width: int, heads: int, head_width: int, mlp_ratio: int) -> None:
        super().__init__()
        self.norm1, self.norm2 = nn.LayerNorm(width), nn.LayerNorm(width)
        self.attn = Attention(width, heads, head_width)
        self.mlp = nn.Sequential(nn.Linear(width, mlp_ratio * width), nn.GELU(),
                                 nn.Linear(mlp_ratio * width, width))

    def forward(self, x: Tensor) -> Tensor:
        x = x + self.attn(self.norm1(x))
        return x + self.mlp(self.norm2(x))


class MAEEncoder(nn.Module):
    """Ray tokens plus harmonic positions through a ViT; sees only the tokens it is given.

    Shapes:
        rays (B, K, S), positions_sh (B, K, 80) or (K, 80) -> (B, K, width).
    """

    def __init__(self, config: MAEConfig) -> None:
        super().__init__()
        self.embed = nn.Linear(config.n_samples, config.width)                 # a ray -> a token
        self.position = nn.Linear(N_SH, config.width, bias=False)             # harmonics -> a position
        self.blocks = nn.Sequential(*(Block(config.width, config.heads, config.head_width, config.mlp_ratio)
                                      for _ in range(config.depth)))
        self.norm = nn.LayerNorm(config.width)

    def forward(self, rays: Tensor, positions_sh: Tensor) -> Tensor:
        x = self.embed(rays) + self.position(positions_sh)                     # (B, K, C)
        return self.norm(self.blocks(x))


class MAEDecoder(nn.Module):
    """Visible latents and mask tokens for the rest, harmonic positions again, then every ray.

    Shapes:
        latent (B, K, width), visible_ids (B, K), positions_sh (R, 80) -> rays (B, R, S).
    """

    def __init__(self, config: MAEConfig) -> None:
        super().__init__()
        self.embed = nn.Linear(config.width, config.decoder_width)
        self.mask_token = nn.Parameter(torch.zeros(config.decoder_width))
        self.position = nn.Linear(N_SH, config.decoder_width, bias=False)
        self.blocks = nn.Sequential(*(Block(config.decoder_width, config.decoder_heads,
                                            config.decoder_head_width, config.mlp_ratio)
                                      for _ in range(config.decoder_depth)))
        self.norm = nn.LayerNorm(config.decoder_width)
        self.head = nn.Linear(config.decoder_width, config.n_samples)           # a token -> a ray
        nn.init.normal_(self.mask_token, std=0.02)

    def forward(self, latent: Tensor, visible_ids: Tensor, positions_sh: Tensor) -> Tensor:
        b, k = visible_ids.shape
        r = len(positions_sh)
        y = self.embed(latent)                                                   # (B, K, D)
        x = self.mask_token.expand(b, r, -1).clone()                             # (B, R, D)
        x.scatter_(1, visible_ids[..., None].expand(b, k, y.shape[2]), y)        # visible slots get latents
        x = x + self.position(positions_sh)                                      # (B, R, D)
        return self.head(self.norm(self.blocks(x)))                              # (B, R, S)


class SphereMAE(nn.Module):
    """The spherical MAE: encoder on a few visible rays, decoder reconstructing all of them.

    Draw the visible set with random_masking and score with masked_mse:
        masking = random_masking(B, R, 0.95, generator)
        loss = masked_mse(model(rays, directions, masking.visible_ids), rays, masking.hidden)

    Args:
        config: sizes (CONFIGS["paper"] or CONFIGS["teach"]).

    Shapes:
        rays (B, R, S), directions (R, 3), visible_ids (B, K) -> every ray reconstructed (B, R, S).
    """

    def __init__(self, config: MAEConfig) -> None:
        super().__init__()
        self.config = config
        self.encoder = MAEEncoder(config)
        self.decoder = MAEDecoder(config)

    def forward(self, rays: Tensor, directions: Tensor, visible_ids: Tensor) -> Tensor:
        """Every ray, (B, R, S), from the rays at visible_ids (B, K); the others are never read."""
        self._check(rays, directions)
        positions = sph_harm(directions.to(rays.dtype))                                  # (R, 80)
        gather = visible_ids[..., None].expand(-1, -1, rays.shape[2])                    # (B, K, S)
        seen = rays.gather(1, gather)                                                    # (B, K, S)
        seen_positions = positions[visible_ids]                                          # (B, K, 80)
        return self.decoder(self.encoder(seen, seen_positions), visible_ids, positions)

    def embed(self, rays: Tensor, directions: Tensor) -> Tensor:
        """Encoder output for every ray, none masked (the fine-tuning input): (R, S) -> (R, width)."""
        if rays.ndim != 2:
            raise ValueError(f"rays must be (R, S), got shape {tuple(rays.shape)}")
        self._check(rays[None], directions)
        return self.encoder(rays[None], sph_harm(directions.to(rays.dtype)))[0]           # (R, C)

    def _check(self, rays: Tensor, directions: Tensor) -> None:
        s = self.config.n_samples
        if rays.ndim != 3 or rays.shape[2] != s:
            raise ValueError(f"rays must be (B, R, {s}) for config {self.config.name!r}, "
                             f"got shape {tuple(rays.shape)}")
        if directions.shape != (rays.shape[1], 3):
            raise ValueError(f"directions must be ({rays.shape[1]}, 3), one per ray, "
                             f"got shape {tuple(directions.shape)}")


class FrozenMAEEncoder(nn.Module):
    """A pretrained MAE encoder in the place of a RayEncoder: rays (n V, S) -> embeddings (n V, width).

    Its weights are frozen (requires_grad False), so train.SphereModel(FrozenMAEEncoder(...), graph)
    trains only the graph network. The token positions are the template's own directions: ray v of
    the input must be the ray of template vertex v, as train.fit_sphere casts them. Several views
    of the template may come stacked, view after view (train.fit's batch, a joined graph); each
    is encoded on its own, as the transformer sees one view's rays at a time.

    Args:
        mae: a pretrained SphereMAE (only its encoder is kept).
        directions: (V, 3) unit vectors of the template, its own frame (e.g. icosphere(4).sphere.directions).
    """

    def __init__(self, mae: SphereMAE, directions: Tensor) -> None:
        super().__init__()
        self.encoder = mae.encoder.requires_grad_(False)
        self.register_buffer("positions_sh", sph_harm(torch.as_tensor(directions, dtype=torch.float32)))
        self.n_samples = mae.config.n_samples
        self.out_channels = mae.config.width

    def forward(self, rays: Tensor) -> Tensor:
        v = len(self.positions_sh)
        if rays.ndim != 2 or rays.shape[1] != self.n_samples or len(rays) == 0 or len(rays) % v:
            raise ValueError(f"rays must be ({v}, {self.n_samples}), one per template vertex (or n views "
                             f"of them stacked, (n * {v}, {self.n_samples})), got shape {tuple(rays.shape)}")
        views = rays.reshape(-1, v, self.n_samples)                                  # (n, V, S)
        return self.encoder(views, self.positions_sh.to(rays.dtype)).reshape(len(rays), -1)   # (n V, C)


# --- checkpoints ------------------------------------------------------------------------------

def model_record(model: SphereMAE) -> dict[str, Any]:
    """The model part of a checkpoint: a plain dict that torch.load(weights_only=True) reads."""
    return {"format": CHECKPOINT_FORMAT, "config_name": model.config.name,
            "config": asdict(model.config), "model": model.state_dict()}


def check_config(record: dict[str, Any], config: MAEConfig, path: str | Path) -> None:
    """Raise one ValueError naming `path` and every field in which the checkpoint differs from `config`."""
    if record.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not a spherical MAE checkpoint (format {record.get('format')!r}, "
                         f"expected {CHECKPOINT_FORMAT!r})")
    saved = record["config"]
    wrong = [f"{f.name}={saved.get(f.name)!r} in the file, {getattr(config, f.name)!r} in config "
             f"{config.name!r}" for f in fields(config)
             if f.name != "name" and saved.get(f.name) != getattr(config, f.name)]
    if wrong:
        raise ValueError(f"{path}: checkpoint config {record['config_name']!r} does not match: " + "; ".join(wrong))


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """A spherical MAE checkpoint's plain dict (weights_only: no code runs), or a ValueError naming the file."""
    return checkpoint.read_checkpoint(path, "mae")


def load_mae(path: str | Path, config: MAEConfig | str | None = None) -> SphereMAE:
    """A SphereMAE with the weights of checkpoint `path`, checked against `config` (default: the file's)."""
    record = read_checkpoint(path)
    if config is None:
        config = MAEConfig(**record["config"])
    config = get_config(config) if isinstance(config, str) else config
    check_config(record, config, path)
    model = SphereMAE(config)
    model.load_state_dict(record["model"])
    return model.eval()


def pretrained_path(name: str = "teach") -> Path:
    """Where the shipped checkpoint of config `name` lives (wof_teach/checkpoints/mae_<name>.pt)."""
    path = CHECKPOINT_DIR / f"mae_{get_config(name).name}.pt"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no shipped checkpoint for config {name!r}; "
                                "tools/make_mae_checkpoint.py makes the teach one")
    return path


def load_pretrained(name: str = "teach") -> SphereMAE:
    """The checkpoint shipped with the package (only "teach" ships), in eval mode."""
    return load_mae(pretrained_path(name), name)
