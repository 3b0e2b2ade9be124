"""Neural networks of the method: ray encoders and message passing on template meshes.

Chapters "Ray encoders", "Message passing", "Gauge equivariance", "Multiresolution" and "One-shot
pericardium" (the boundary read-out). Every graph model is built as Model(in_channels,
out_channels, ...) and called as model(x, mesh) with x (V, C); what a
model derives from the mesh is kept on the mesh (`priors.Mesh.derived`), once per template."""

from .batch import batch_graph
from .boundary import BoundaryHead, BoundaryTerms, LocalEvidence
from .encoder import SPHERE_BLOCKS, TUBE_BLOCKS, EdgePlaces, RayBlock, RayEncoder, soft_argmax_places
from .gat import GAT, GCN
from .gem import GEMCNN, GEMConv, GEMResBlock, RegularNonlinearity
from .geometry import GemGeometry, change_gauges, gem_geometry, join_gem_geometries, with_turned_gauges
from .gem_reference import gem_conv_reference
from .pool import PoolGeometry, join_pool_geometries, pool, pool_geometry, unpool
from .unet import (GEMUNet, MultiresGeometry, change_multires_gauges, join_multires_geometries,
                   multires_geometry, unet_levels, with_turned_multires_gauges)

__all__ = ["BoundaryHead", "BoundaryTerms", "EdgePlaces", "GAT", "GCN", "GEMCNN", "GEMConv", "GEMResBlock", "GEMUNet",
           "GemGeometry", "LocalEvidence", "MultiresGeometry", "PoolGeometry", "RayBlock",
           "RayEncoder", "RegularNonlinearity",
           "SPHERE_BLOCKS", "TUBE_BLOCKS", "batch_graph", "change_gauges", "change_multires_gauges",
           "gem_conv_reference", "gem_geometry", "join_gem_geometries", "join_multires_geometries",
           "join_pool_geometries", "multires_geometry", "pool", "pool_geometry",
           "soft_argmax_places", "unet_levels", "unpool", "with_turned_gauges", "with_turned_multires_gauges"]
