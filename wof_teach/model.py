"""Build the one-shot sphere model from a plain specification: a ray encoder, a graph network, a read-out.

Chapters "Message passing" and "One-shot pericardium". The specification is what a checkpoint
stores, so `wof predict` rebuilds the very network `wof fit` trained from the file alone.
Rays are (V, S) intensities in HU of one icosphere template; outputs (V, n_outputs) are in units
of the ray length.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from torch import Tensor, nn

from wof_teach import mae, raycast
from wof_teach.nn import GAT, GEMCNN, BoundaryHead, BoundaryTerms, GEMUNet, RayEncoder
from wof_teach.nn.boundary import PRIOR_WIDTH
from wof_teach.priors import Mesh, icosphere

GRAPHS = {"gat": GAT, "gem-cnn": GEMCNN, "gem-unet": GEMUNet}
# the 1D ResNet trained with the net (and with a ray-position channel); the MAE frozen / fine-tuned
ENCODERS = ("conv", "conv-pos", "mae", "mae-tuned")
# the paper's linear read-out of each vertex's graph feature; or nn.BoundaryHead (not in the paper)
HEADS = ("linear", "boundary")


class SphereModel(nn.Module):
    """Ray encoder, graph network, read-out: rays (V, S) in HU of one template -> (V, C_out).

    The output is in units of the ray length (n_samples * step_mm of the view that made the rays).
    Without a head the graph's own linear read-out is the output (the paper); with a
    `BoundaryHead` the graph gives each ray a prior on where the boundary lies and the head
    places it on the ray's own samples.
    """

    def __init__(self, encoder: nn.Module, graph: nn.Module, head: BoundaryHead | None = None) -> None:
        super().__init__()
        self.encoder, self.graph, self.head = encoder, graph, head

    def forward(self, rays_hu: Tensor, mesh: Mesh) -> Tensor:
        return self.outputs_and_prior(rays_hu, mesh)[0]                          # (V, C_out)

    def outputs_and_prior(self, rays_hu: Tensor, mesh: Mesh) -> tuple[Tensor, Tensor | None]:
        """The outputs (V, C_out) and, with a boundary head, what its prior alone predicts
        (V, C_out; `BoundaryHead.prior_outputs`, trained too by `train.fit`), else None."""
        rays, y = self._graph_outputs(rays_hu, mesh)
        if self.head is None:
            return y, None
        return self.head(rays, y), self.head.prior_outputs(y)

    def evidence_loss(self, rays_hu: Tensor, target: Tensor, ray_weights: Tensor | None = None) -> Tensor:
        """The boundary head's `BoundaryHead.evidence_loss` on rays (V, S) in HU against target
        positions (V, B), ray lengths (a model with that head), optionally weighted per ray (V,)."""
        if self.head is None:
            raise ValueError("this model reads its radii out linearly (head 'linear'): it has no "
                             "boundary evidence")
        return self.head.evidence_loss(raycast.normalize_hu(rays_hu, raycast.CT_WINDOW_HU), target,
                                       ray_weights)

    def boundary_terms(self, rays_hu: Tensor, mesh: Mesh) -> BoundaryTerms:
        """The boundary head's evidence, prior and posterior per ray (a model with that head)."""
        if self.head is None:
            raise ValueError("this model reads its radii out linearly (head 'linear'): it has no "
                             "boundary terms")
        return self.head.terms(*self._graph_outputs(rays_hu, mesh))

    def _graph_outputs(self, rays_hu: Tensor, mesh: Mesh) -> tuple[Tensor, Tensor]:
        """The normalised rays (V, S) and the graph network's outputs (V, C_graph) on them."""
        rays = raycast.normalize_hu(rays_hu, raycast.CT_WINDOW_HU)                # (V, S)
        return rays, self.graph(self.encoder(rays), mesh)


@dataclass(frozen=True)
class ModelSpec:
    """Everything needed to rebuild a SphereModel (weights aside)."""

    graph: str = "gat"              # one of GRAPHS
    encoder: str = "conv"           # one of ENCODERS
    n_outputs: int = 1              # per ray: 1 (pericardium), 2 (LV: r_in, r_myo)
    level: int = 4                  # icosphere level of the template (paper: 4)
    mae_config: str = "teach"       # the MAE's config name, for encoder "mae" / "mae-tuned"
    head: str = "linear"            # one of HEADS (checkpoints from before the field: "linear")
    prior_width: float = PRIOR_WIDTH   # the boundary head's prior width, ray lengths

    def __post_init__(self) -> None:
        if self.graph not in GRAPHS:
            raise ValueError(f"graph {self.graph!r}: expected one of {sorted(GRAPHS)}")
        if self.encoder not in ENCODERS:
            raise ValueError(f"encoder {self.encoder!r}: expected one of {list(ENCODERS)}")
        if self.head not in HEADS:
            raise ValueError(f"head {self.head!r}: expected one of {list(HEADS)}")
        if not 0 <= self.level <= 6:
            raise ValueError(f"level {self.level}: expected an icosphere level 0..6")

    def to_record(self) -> dict[str, Any]:
        return asdict(self)


def build_model(spec: ModelSpec, *, pretrained: mae.SphereMAE | None = None) -> SphereModel:
    """A fresh SphereModel for `spec`.

    Args:
        spec: graph, encoder, read-out head, outputs and template level. With the boundary
            head, several outputs are nested boundaries (first, then the gaps: r_in, r_myo).
        pretrained: the MAE whose encoder to use for encoder "mae"/"mae-tuned" (default: the
            shipped checkpoint of spec.mae_config). Loading a checkpoint overwrites it anyway.
    """
    template = icosphere(spec.level)
    if spec.encoder in ("conv", "conv-pos"):
        encoder: nn.Module = RayEncoder(position=spec.encoder == "conv-pos")
        width = encoder.out_channels
    else:
        source = pretrained if pretrained is not None else mae.load_pretrained(spec.mae_config)
        encoder = mae.FrozenMAEEncoder(source, template.sphere.directions)
        if spec.encoder == "mae-tuned":
            encoder.encoder.requires_grad_(True)
        width = encoder.out_channels
    if spec.head == "linear":
        return SphereModel(encoder, GRAPHS[spec.graph](width, spec.n_outputs))
    head = BoundaryHead(spec.n_outputs, nested=True, prior_width=spec.prior_width)
    return SphereModel(encoder, GRAPHS[spec.graph](width, head.prior_channels), head)
