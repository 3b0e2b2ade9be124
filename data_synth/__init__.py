"""Synthetic CCTA phantoms generated in code, with exact ground truth.

Chapter "Synthetic CCTA". Modules, from the bottom up:

- shapes: implicit shapes in world mm (ellipsoids, planes, capsules, star shapes, tubes, CSG);
- heart: chambers, great vessels and the pericardial sac;
- coronary: LM, LAD, LCx and RCA centerlines, tapering lumens, stenoses and plaque;
- phantom: everything one seed draws, with the HU table and exact structures;
- ct: voxel grids, partial volume, point-spread blur, correlated noise;
- render: heart scans and coronary patches as subjects (wof_teach.io);
- cohort: subject folders on disk, `python -m data_synth cohort ... [--style lean]`;
- styles: the two generators, "fatty" (the default: the modules above) and "lean":
  - convex: smooth polytopes and tapered bodies (convex, so star-shaped from any inner point);
  - lean_heart: tapered LV with valve openings, a sac of support planes;
  - lean_phantom: epicardial fat only, slim thorax, diluted contrast;
  - lean_render: oblique anisotropic grids, wide slice profile, band-pass noise.
"""
