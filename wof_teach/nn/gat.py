"""Message passing on the template graph: a plain GCN and the paper's graph attention network.

Chapter "Message passing". Vertex features are (V, C) per template vertex; the graph is the
template mesh's edges in both directions (priors.Mesh.edge_index, row 0 source, row 1 target),
plus self-loops, which PyTorch Geometric's layers add themselves.
"""

from __future__ import annotations

from torch import Tensor, nn
from torch_geometric.nn import GATv2Conv, GCNConv

from wof_teach.priors import Mesh

GAT_LAYERS, GAT_HEADS, GAT_HEAD_CHANNELS = 3, 4, 32    # appendix A.3: ~84.6K parameters
GCN_WIDTH = 64


class GAT(nn.Module):
    """GATv2 layers with concatenated heads and ELU, then a linear read-out per vertex.

    Args:
        in_channels: features per vertex (the ray encoder's 64 for the sphere).
        out_channels: predictions per vertex (1 radius; 2 for the nested LV radii).
        layers, heads, head_channels: the paper's 3, 4 and 32.

    Shapes:
        x (V, in_channels), mesh with V vertices -> (V, out_channels).
    """

    def __init__(self, in_channels: int, out_channels: int, *, layers: int = GAT_LAYERS,
                 heads: int = GAT_HEADS, head_channels: int = GAT_HEAD_CHANNELS) -> None:
        super().__init__()
        width = heads * head_channels
        self.convs = nn.ModuleList(
            GATv2Conv(in_channels if i == 0 else width, head_channels, heads=heads)
            for i in range(layers))
        self.head = nn.Linear(width, out_channels)

    def forward(self, x: Tensor, mesh: Mesh) -> Tensor:
        _check_features(x, mesh)
        edge_index = mesh.edge_index.to(x.device)
        for conv in self.convs:
            x = nn.functional.elu(conv(x, edge_index))          # (V, heads * head_channels)
        return self.head(x)                                      # (V, out_channels)


class GCN(nn.Module):
    """Kipf & Welling graph convolutions: every neighbour weighted by degree alone (isotropic).

    Shapes:
        x (V, in_channels), mesh with V vertices -> (V, out_channels).
    """

    def __init__(self, in_channels: int, out_channels: int, *, layers: int = 3, width: int = GCN_WIDTH) -> None:
        super().__init__()
        sizes = [in_channels] + [width] * (layers - 1) + [out_channels]
        self.convs = nn.ModuleList(GCNConv(a, b) for a, b in zip(sizes[:-1], sizes[1:]))

    def forward(self, x: Tensor, mesh: Mesh) -> Tensor:
        _check_features(x, mesh)
        edge_index = mesh.edge_index.to(x.device)
        for i, conv in enumerate(self.convs):
            x = conv(x, edge_index)
            if i < len(self.convs) - 1:
                x = nn.functional.relu(x)
        return x


def _check_features(x: Tensor, mesh: Mesh) -> None:
    if x.ndim != 2 or x.shape[0] != mesh.n_vertices:
        raise ValueError(f"x must be (V, C) with V = {mesh.n_vertices} mesh vertices, got {tuple(x.shape)}")
