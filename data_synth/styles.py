"""Phantom styles: two independently written generators behind one name.

Chapter "Synthetic CCTA". A method trained on one phantom must mesh unseen ones; measured on
one generator only, it may learn the generator instead. So data_synth has two styles, and every
fold table is reported on both:

- "fatty" (the default, data_synth.phantom + data_synth.render): a degree-6 star-shaped sac
  embedded in mediastinal fat (fat inside and outside it), ellipsoidal LV open over the whole
  valve plane, blood 300-500 HU, near-isotropic 0.8-1.25 mm voxels tilted up to 20 degrees,
  12 mm margin, coronaries; heart scans and coronary patches.
- "lean" (data_synth.lean_phantom + data_synth.lean_render): a smooth-polytope sac with a flat
  diaphragmatic face, epicardial fat only (lung, soft tissue, diaphragm and the descending
  aorta right outside the pericardium), tapered LV with regional wall thickness and a valve lid
  with mitral and aortic openings, diluted contrast (blood 320-380 HU), band-pass noise, a wider
  slice profile, thin anisotropic voxels on a grid tilted 10-45 degrees with permuted and
  flipped axes, 6-30 mm margins per side; heart scans only.
"""

from __future__ import annotations

import numpy as np

from data_synth import lean_render, render
from data_synth.lean_phantom import STYLE as LEAN, LeanPhantom
from data_synth.phantom import Phantom
from wof_teach import io

FATTY = "fatty"
STYLES = (FATTY, LEAN)
DEFAULT_STYLE = FATTY
LEAN_SCAN_STREAM = 1          # the lean scan draws from default_rng([seed, kind index, 1])


def check_style(style: str) -> str:
    """`style` if it names a style, else a ValueError listing the choices."""
    if style not in STYLES:
        raise ValueError(f"style {style!r}: expected one of {STYLES}")
    return style


def check_kind(style: str, kind: str) -> None:
    """The lean style makes heart scans only: a clear error for any other kind."""
    if check_style(style) == LEAN and kind != "heart":
        raise ValueError(f"style {style!r} with kind {kind!r}: the lean style makes heart scans only "
                         f"(no coronaries); use style {FATTY!r} for kind {kind!r}")


def draw_phantom(style: str, seed: int) -> Phantom | LeanPhantom:
    """The phantom one seed draws in `style`."""
    return Phantom.draw(seed) if check_style(style) == FATTY else LeanPhantom.draw(seed)


def make_scan(style: str, kind: str, kind_index: int, phantom: Phantom | LeanPhantom, seed: int,
              spacing_mm: np.ndarray | None = None) -> tuple[io.Subject, object]:
    """The subject and its scan parameters: the fatty style exactly as data_synth.render makes them."""
    check_kind(style, kind)
    if style == FATTY:
        rng = np.random.default_rng([seed, kind_index])     # the scan's own stream
        make = render.heart_subject if kind == "heart" else render.coronary_subject
        return make(phantom, rng, spacing_mm)
    rng = np.random.default_rng([seed, kind_index, LEAN_SCAN_STREAM])
    return lean_render.lean_heart_subject(phantom, rng, spacing_mm)


def phantom_from_dict(d: dict) -> Phantom | LeanPhantom:
    """Rebuild a phantom of either style from its to_dict (records without "style" are fatty)."""
    style = check_style(d.get("style", FATTY))
    return Phantom.from_dict(d) if style == FATTY else LeanPhantom.from_dict(d)


def scan_from_dict(style: str, scan: dict) -> render.ScanParams | lean_render.LeanScanParams:
    """Rebuild a scan record (truth/phantom.json's "scan") of either style."""
    if check_style(style) == FATTY:
        return render.ScanParams(
            kind=scan["kind"], spacing_mm=np.array(scan["spacing_mm"]), rotation=np.array(scan["rotation"]),
            flips=np.array(scan["flips"]), fwhm_mm=scan["fwhm_mm"], noise_hu=scan["noise_hu"],
            noise_correlation_mm=scan["noise_correlation_mm"], vessel=scan["vessel"])
    arrays = {"spacing_mm", "rotation", "flips", "fwhm_mm", "margin_lo_mm", "margin_hi_mm"}
    return lean_render.LeanScanParams(**{k: np.array(v) if k in arrays else v for k, v in scan.items()})
