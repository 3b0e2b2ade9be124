"""Check a reader's exercise answers and say specifically what is wrong.

Every chapter's exercises. A checker takes the reader's function, runs it on cases whose answers
can be worked out by hand, and returns a :class:`CheckResult` that shows as ``4/4 cases pass``
or as the first failing case with a hint. Positions are world mm, like the rest of the library.
core holds the machinery (Case, run_cases, CheckResult) and inputs the check that a reader's
function leaves its array arguments unchanged; each other module holds one chapter's checkers,
named after its notebook (intro, synthetic_ccta, priors, ... one_shot_lv_myo)."""

from .core import ATOL_MM, RTOL, Case, CheckResult, run_cases
from .gauge_equivariance import check_rotate_features, check_transport_angle
from .intro import _ray_sphere_radius, check_ray_ellipsoid_radius, check_ray_sphere_radius
from .measuring import check_dice, check_triangle_quality
from .message_passing import check_attention_aggregation, check_mean_aggregation
from .multiresolution import check_pool_mean, check_unpool_vectors
from .one_shot_lumen import check_diameter_stenosis, check_first_exit
from .one_shot_lv_myo import check_balanced_myo_loss, check_nested_radii
from .one_shot_pericardium import check_boundary_position, check_equivalent_radius, check_last_exit
from .priors import check_cylinder_rings, check_subdivide
from .ray_casting import check_ray_points, check_trilinear
from .ray_encoders import check_output_length, check_receptive_field
from .spherical_mae import check_masked_mse, check_nearest_visible
from .synthetic_ccta import check_paint_layer, check_stenosis_profile
from .your_own_data import check_labels_to_masks, check_voxel_to_ras

__all__ = [
    "ATOL_MM", "RTOL", "Case", "CheckResult", "check_attention_aggregation",
    "check_balanced_myo_loss", "check_boundary_position", "check_cylinder_rings", "check_diameter_stenosis",
    "check_dice", "check_equivalent_radius", "check_first_exit",
    "check_last_exit", "check_masked_mse", "check_mean_aggregation", "check_nearest_visible",
    "check_nested_radii", "check_output_length", "check_paint_layer", "check_pool_mean",
    "check_ray_ellipsoid_radius", "check_ray_points", "check_ray_sphere_radius",
    "check_receptive_field", "check_rotate_features", "check_stenosis_profile", "check_subdivide",
    "check_transport_angle", "check_triangle_quality", "check_trilinear", "check_unpool_vectors",
    "check_labels_to_masks", "check_voxel_to_ras", "run_cases",
]
