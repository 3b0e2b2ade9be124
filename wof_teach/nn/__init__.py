"""Neural networks of the method: ray encoders and message passing on template meshes.

Chapters "Ray encoders", "Message passing" and "Gauge equivariance". Every graph model is
built as Model(in_channels, out_channels, ...) and called as model(x, mesh) with x (V, C)."""

from .encoder import SPHERE_BLOCKS, TUBE_BLOCKS, RayBlock, RayEncoder
from .gat import GAT, GCN
from .gem import GEMCNN, GEMConv, GEMResBlock, RegularNonlinearity
from .gem_geometry import GemGeometry, gem_geometry

__all__ = ["GAT", "GCN", "GEMCNN", "GEMConv", "GEMResBlock", "GemGeometry", "RayBlock", "RayEncoder",
           "RegularNonlinearity", "SPHERE_BLOCKS", "TUBE_BLOCKS", "gem_geometry"]
