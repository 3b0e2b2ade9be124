"""The shipped one-shot checkpoints (tools/make_fit_checkpoints.py, tools/make_lumen_checkpoint.py)
on a phantom they never saw.

What the chapters "One-shot pericardium" and "One-shot LV and myocardium" load must do its job:
beat the trivial predictor on an unseen phantom (the pericardium model also on one of the other
phantom style, which it never saw a scan of), and give the same DSC when the same patient comes
on another grid: voxel axes permuted and flipped or int16 (within 0.01), or resampled on a grid
turned by an arbitrary angle (within 0.02). Resampling is
scipy.ndimage.map_coordinates, which none of this library's code uses. The lumen checkpoint of
chapter "One-shot coronary lumen" must beat the trivial tube on an unseen coronary patch and give
the same DSC in another voxel order and as int16.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.ndimage import map_coordinates
from scipy.spatial.transform import Rotation

from data_synth import cohort
from wof_teach import pipeline, train
from wof_teach.evaluate import score_masks

AIR_HU = -1000.0
UNSEEN_SEED = 90210                     # not among the checkpoint's training or scored phantoms


@pytest.fixture(scope="module", params=["pericardium", "lv-myo"])
def fitted(request):
    return pipeline.load_fitted(pipeline.shipped_fit(request.param))


@pytest.fixture(scope="module")
def unseen_subject():
    return cohort.make_subject("heart", UNSEEN_SEED)[0]


def dsc(fitted, subject) -> dict[str, float]:
    masks = train.predict(fitted.model, fitted.task, subject, fitted.config).masks
    return {s: v["dice"] for s, v in score_masks(masks, subject.masks, subject.affine).items()}


def turned_copy(subject, degrees: float = 27.0, axis=(0.3, -0.5, 0.8)):
    """The same patient resampled on a grid turned by `degrees` about `axis` through the image
    centre (spacing kept, shape grown to hold the turned field of view): trilinear HU, masks by
    trilinear interpolation of 0/1 thresholded at 0.5."""
    a = subject.affine
    centre = a[:3, :3] @ ((np.array(subject.shape) - 1) / 2) + a[:3, 3]
    turn = Rotation.from_rotvec(np.radians(degrees) * np.asarray(axis) / np.linalg.norm(axis)).as_matrix()
    linear = turn @ a[:3, :3]
    shape = tuple(int(np.ceil(n * 1.15)) for n in subject.shape)
    new = np.eye(4)
    new[:3, :3] = linear
    new[:3, 3] = centre - linear @ ((np.array(shape) - 1) / 2)
    ijk = np.stack(np.meshgrid(*[np.arange(n) for n in shape], indexing="ij"), 0).reshape(3, -1)
    old_ijk = np.linalg.solve(a, new @ np.vstack([ijk, np.ones(ijk.shape[1])]))[:3]        # (3, N)
    sample = lambda v, fill: map_coordinates(v.astype(np.float32), old_ijk, order=1, mode="constant",
                                             cval=fill).reshape(shape)
    return replace(subject, image_hu=sample(subject.image_hu, AIR_HU), affine=new,
                   masks={k: sample(m, 0.0) >= 0.5 for k, m in subject.masks.items()})


def permuted_flipped_int16(subject):
    """The same image with voxel axes (j, k, i), the new last axis flipped, stored as int16."""
    move = lambda v: np.ascontiguousarray(np.transpose(v, (1, 2, 0))[:, :, ::-1])
    n_i = subject.shape[0]
    new_to_old = np.zeros((4, 4))
    new_to_old[0, 2], new_to_old[0, 3] = -1.0, n_i - 1          # i = n_i - 1 - k'
    new_to_old[1, 0] = new_to_old[2, 1] = new_to_old[3, 3] = 1.0   # j = i', k = j'
    return replace(subject, image_hu=np.round(move(subject.image_hu)).astype(np.int16),
                   affine=subject.affine @ new_to_old, masks={k: move(m) for k, m in subject.masks.items()})


def beats_the_trivial_predictor(fitted, subject, dsc_margin: float, hd95_margin_mm: float) -> None:
    record = fitted.record
    assert record["provenance"]["script"] == "tools/make_fit_checkpoints.py"
    train_name = record["training"]["subjects"][0]                 # heart_<style>_<grid>_<seed>
    train_subject = cohort.make_subject("heart", int(train_name.rsplit("_", 1)[1]))[0]
    task = fitted.task
    ball = task.trivial_masks(train_subject.masks, train_subject.affine,
                              subject.landmarks_mm[task.landmark], subject.affine, subject.shape)
    trivial = score_masks(ball, subject.masks, subject.affine)
    masks = train.predict(fitted.model, task, subject, fitted.config).masks
    model = score_masks(masks, subject.masks, subject.affine)
    for structure in model:
        assert model[structure]["dice"] > trivial[structure]["dice"] + dsc_margin, (structure, model, trivial)
        assert model[structure]["hd95_mm"] < trivial[structure]["hd95_mm"] - hd95_margin_mm, (structure, model, trivial)


def test_shipped_fit_beats_the_trivial_predictor_on_an_unseen_phantom(fitted, unseen_subject):
    beats_the_trivial_predictor(fitted, unseen_subject, dsc_margin=0.05, hd95_margin_mm=2.0)


def test_shipped_pericardium_fit_beats_the_ball_on_a_phantom_of_the_other_style():
    fitted = pipeline.load_fitted(pipeline.shipped_fit("pericardium"))
    lean = cohort.make_subject("heart", UNSEEN_SEED, style="lean")[0]
    beats_the_trivial_predictor(fitted, lean, dsc_margin=0.02, hd95_margin_mm=2.0)


def test_another_voxel_order_and_int16_give_the_same_dsc_within_0_01(fitted, unseen_subject):
    a, b = dsc(fitted, unseen_subject), dsc(fitted, permuted_flipped_int16(unseen_subject))
    for structure in a:
        assert abs(a[structure] - b[structure]) <= 0.01, (structure, a, b)


def test_a_copy_resampled_on_a_turned_grid_gives_the_same_dsc_within_0_02(fitted, unseen_subject):
    turned = turned_copy(unseen_subject)
    assert abs(np.linalg.det(turned.affine[:3, :3]) - np.linalg.det(unseen_subject.affine[:3, :3])) < 1e-6
    for structure in fitted.task.structures:                # the resampling keeps each volume (3 %)
        assert turned.masks[structure].sum() == pytest.approx(unseen_subject.masks[structure].sum(), rel=0.03)
    a, b = dsc(fitted, unseen_subject), dsc(fitted, turned)
    for structure in a:
        assert abs(a[structure] - b[structure]) <= 0.02, (structure, a, b)


# ------------------------------------------------------------------ the lumen (tools/make_lumen_checkpoint.py)

@pytest.fixture(scope="module")
def lumen_fit():
    return pipeline.load_fitted(pipeline.shipped_fit("lumen"))


@pytest.fixture(scope="module")
def unseen_patch():
    return cohort.make_subject("coronary", UNSEEN_SEED)[0]


def lumen_scores(subject, mask, prior: str) -> dict[str, float]:
    """DSC and HD95 of a lumen mask against the reference within the rays' reach (6.4 mm of a
    centerline; tools/lumen_folds.py's 'lumen_in_reach')."""
    from wof_teach.tasks import lumen
    rays = [lumen.vessel_rays(c, prior) for c in subject.centerlines]
    reach = lumen.trivial_lumen_mask(lumen.RAY_LENGTH_MM, rays, subject.affine, subject.shape)
    s = score_masks({"lumen": mask}, {"lumen": subject.masks["lumen"] & reach}, subject.affine)["lumen"]
    return {"dice": s["dice"], "hd95_mm": s["hd95_mm"], "assd_mm": s["assd_mm"]}


def test_shipped_lumen_fit_beats_the_trivial_tube_on_an_unseen_patch(lumen_fit, unseen_patch):
    from wof_teach.tasks import lumen
    from wof_teach.train_lumen import predict_lumen
    made = lumen_fit.record["provenance"]
    assert made["script"] == "tools/make_lumen_checkpoint.py"
    prior = lumen_fit.config.prior
    model = lumen_scores(unseen_patch, predict_lumen(lumen_fit.model, unseen_patch, prior).mask, prior)
    rays = [lumen.vessel_rays(c, prior) for c in unseen_patch.centerlines]
    tube = lumen.trivial_lumen_mask(made["train_radius_mm"], rays, unseen_patch.affine, unseen_patch.shape)
    trivial = lumen_scores(unseen_patch, tube, prior)
    assert model["dice"] > trivial["dice"] + 0.03, (model, trivial)
    assert model["assd_mm"] < trivial["assd_mm"], (model, trivial)


def test_shipped_lumen_fit_gives_the_same_dsc_in_another_voxel_order_and_int16(lumen_fit, unseen_patch):
    from wof_teach.train_lumen import predict_lumen
    prior = lumen_fit.config.prior
    moved = permuted_flipped_int16(unseen_patch)
    a = lumen_scores(unseen_patch, predict_lumen(lumen_fit.model, unseen_patch, prior).mask, prior)
    b = lumen_scores(moved, predict_lumen(lumen_fit.model, moved, prior).mask, prior)
    assert abs(a["dice"] - b["dice"]) <= 0.01, (a, b)
