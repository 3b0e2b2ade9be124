"""Read, write and validate the subject folder (DESIGN.md), the project's one data contract.

Chapter "Synthetic CCTA". Positions are world mm (the image affine's frame, nibabel RAS+); voxel
indices never leave this package and raycast.py. See each module: subject (the file names, Subject
and Centerline, the checks), coords (voxel <-> world), load (load_subject, load_masks), save
(save_subject, write_mask), atomic (atomic_folder), nrrd (read_nrrd, write_nrrd), convert (real
layouts into subject folders: MM-WHS label maps, ASOCA NRRD + centerlines), chapter "Your own data"."""

from .atomic import atomic_folder
from .convert import (MMWHS_CODES, PERICARDIUM_CLOSING_MM, convert_asoca, convert_mmwhs, label_codes,
                      mask_center_mm, mmwhs_masks)
from .coords import outside_image, voxel_to_world, world_to_voxel
from .load import NIFTI_ERRORS, VESSEL_KEYS, load_masks, load_subject
from .nrrd import LPS, RAS, NrrdImage, nrrd_affine, read_nrrd, write_nrrd
from .save import (GZIP_LEVEL, GZIP_MTIME, INT16, JSON_DECIMALS, NIFTI_XFORM_SCANNER,
                   save_subject, write_mask)
from .subject import (CENTERLINES, CENTERLINES_FILE, GRID_ATOL_MM, HALF_VOXEL, IMAGE_FILE,
                      LANDMARKS, LANDMARKS_FILE, MASKS_DIR, MIN_VOXEL_VOLUME_MM3, NIFTI_SUFFIX,
                      STRUCTURES, Centerline, PathLike, Subject, SubjectError)

__all__ = [
    "CENTERLINES", "CENTERLINES_FILE", "GRID_ATOL_MM", "GZIP_LEVEL", "GZIP_MTIME", "HALF_VOXEL",
    "IMAGE_FILE", "INT16", "JSON_DECIMALS", "LANDMARKS", "LANDMARKS_FILE", "LPS", "MASKS_DIR",
    "MIN_VOXEL_VOLUME_MM3", "MMWHS_CODES", "NIFTI_ERRORS", "NIFTI_SUFFIX", "NIFTI_XFORM_SCANNER",
    "PERICARDIUM_CLOSING_MM", "RAS", "STRUCTURES", "VESSEL_KEYS", "Centerline", "NrrdImage",
    "PathLike", "Subject", "SubjectError", "atomic_folder", "convert_asoca", "convert_mmwhs",
    "label_codes", "load_masks", "load_subject", "mask_center_mm", "mmwhs_masks", "nrrd_affine",
    "outside_image", "read_nrrd", "save_subject", "voxel_to_world", "world_to_voxel", "write_mask",
    "write_nrrd",
]
