"""`wof fit` and `wof predict` as library calls: subject folders in, a checkpoint or mesh folders out.

Chapters "One-shot pericardium" and "Your own data". Each function owns its configuration (the
paper's defaults per task, appendix A.3), checks every input before it writes anything, and
writes all or nothing (a checkpoint through a temporary file, an output folder built aside and
renamed into place).
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable, Iterator, NamedTuple, Sequence

import torch
from tqdm.auto import tqdm

from wof_teach import checkpoint, io, mae, train
from wof_teach.model import ModelSpec, SphereModel, build_model
from wof_teach.nn.boundary import PRIOR_WIDTH
from wof_teach.priors import Mesh, icosphere
from wof_teach.surfaces import MESH_FORMATS, capped, write_mesh
from wof_teach.tasks import TASKS, SphereTask, get_task
from wof_teach.tasks.lumen import LUMEN
from wof_teach.schedule import cycles_steps
from wof_teach.train import FitConfig, FitLog, fit, paper_config, predict, training_scan, with_harmonic_degrees
from wof_teach.train_lumen import (LUMEN_EVIDENCE_STRIDE, LUMEN_PRIOR_WIDTH, LumenFitConfig, build_lumen_model, fit_lumen, predict_lumen,
                                   vessels_for_fit)

MESHES_DIR = "meshes"
# CPU trade-off: a level-4 step (2562 rays) costs ~5x a level-3 step (642 rays); the paper uses 4.
DEFAULT_LEVEL = 3


@dataclass(frozen=True)
class FitDefaults:
    """What a task gets when the command names nothing: the network and how long it trains."""

    graph: str
    encoder: str
    head: str = "linear"             # model.HEADS: the paper's linear read-out or nn.BoundaryHead
    prior_width: float = PRIOR_WIDTH  # the boundary head's prior width, ray lengths
    steps: int = train.PAPER_WARMUP + cycles_steps(train.PAPER_T0, train.PAPER_T_MULT, train.PAPER_CYCLES)
    intensity: bool = False          # add INTENSITY_DRAWS to the paper's augmentation
    harmonic_mm: float = 0.0         # train.FitConfig.harmonic_mm: the harmonic filter's threshold
    warp_mm: float = 0.0             # train.FitConfig.warp_mm: the views' sine warp (WARP_MM or 0)


# The harmonic filter's threshold, mm (train.FitConfig.harmonic_mm; sphere_functions): a radius
# further than this from the robust spherical-harmonic fit of the whole shape becomes the fit.
# Chosen on a development cohort (data_synth cohort seed 2424, 6 phantoms per style, used by no
# fold table) with the shipped checkpoints of 8eb9271 / 6b127b8, trained on one fatty phantom:
# pericardium fatty DSC 0.968 -> 0.978, HD95 6.32 -> 3.22 mm; lean 0.908 -> 0.922, 10.49 -> 6.77
# mm (the degree read off the training scan: 6; degrees 4-5 did better on lean, 7-8 worse on
# both). LV cavity fatty HD95 3.78 -> 4.06, lean 9.53 -> 9.29 mm: no clear gain, so off there.
HARMONIC_MM = 3.0

# Intensity draws (not in the paper): contrast gain 0.75-1.35 about 0 HU, offset +-30 HU, noise
# up to 15 HU. Without them an LV fit on a scan with 360 HU blood put the endocardium ~25 mm
# outside the wall on every ray of test scans with 470-480 HU blood (3 of 5 unseen phantoms).
INTENSITY_DRAWS = dict(gain_range=(0.75, 1.35), offset_hu=30.0, noise_hu=15.0)

# Shape draws (not in the paper; an option, off in every default): every training view read
# through an augment.SineWarp of amplitude up to WARP_MM and wavelength 80-160 mm (slope at most
# 0.47), so one training scan shows the network LVs of other proportions (a zoom keeps them).
# Measured for the LV (default fit on fatty fold 0's phantom, the development cohort of
# HARMONIC_MM, one seed), without -> with: cavity fatty DSC 0.947 -> 0.931, HD95 3.85 -> 5.31 mm;
# lean 0.879 -> 0.878, 7.97 -> 7.25 mm; myocardium fatty 0.898 -> 0.887, 3.51 -> 3.78 mm; lean
# 0.740 -> 0.784, 8.76 -> 6.60 mm. The network still puts the valve plane at a near-fixed
# distance instead of reading it, now a worse one on the training style: not adopted.
WARP_MM = 6.0

# Measured on data_synth phantoms (one training scan, unseen ones, level 3, appendix A.3; the
# numbers are in results/ and the closing notes of issue 12). With the paper's linear read-out,
# GAT + the 1D encoder led for the pericardium (DSC 0.915 vs 0.862 for GEM-UNet + MAE) and
# GEM-UNet + MAE with the intensity draws for the LV (cavity 0.848, myocardium 0.660; GEM-CNN +
# MAE 0.811, 0.617). The boundary read-out (nn.BoundaryHead, its prior trained on the task loss
# too) is ahead on the training style and on the other one. The shipped checkpoints
# (tools/make_fit_checkpoints.py, trained on fatty fold 0, 10 unseen per style), linear ->
# boundary: pericardium fatty DSC 0.927 -> 0.973, HD95 8.6 -> 4.9 mm; lean 0.854 -> 0.910,
# 12.3 -> 8.9 mm (the ball 0.802, 16.3 mm); LV cavity fatty 0.894 -> 0.947, 6.1 -> 3.4 mm;
# lean 0.770 -> 0.841, 11.9 -> 10.5 mm (the ball 10.7 mm); myocardium fatty 0.781 -> 0.890, lean
# 0.561 -> 0.676. For the pericardium the prior's width and the intensity draws decided the
# other style: width 0.04 without draws, lean 0.839 / 12.0 mm (fatty 0.977 / 3.3 mm); with
# draws 0.857 / 11.6 mm (fatty 0.974 / 4.3 mm); width 0.02 with draws, the figures above. The LV
# keeps 0.04 (not yet measured at 0.02). Without the prior's own loss the head fell below the
# ball on the lean style (pericardium DSC 0.764 vs 0.802), which tests/test_shipped_fits.py
# refuses. With the harmonic filter (HARMONIC_MM) the pericardium fold table (5 folds per style,
# results/one_shot_pericardium.md) reads fatty DSC 0.967, HD95 3.81 mm; lean 0.973, 2.17 mm (the
# same fits unfiltered 0.959 / 6.55 and 0.964 / 5.91; the ball 0.807 / 16.2 and 0.817 / 15.6), and
# the shipped checkpoint, trained on fatty, lean 0.924 / 5.73 mm.
DEFAULTS = {"pericardium": FitDefaults("gat", "conv", head="boundary", prior_width=0.02,
                                       intensity=True, harmonic_mm=HARMONIC_MM),
            "lv-myo": FitDefaults("gem-unet", "mae", head="boundary", intensity=True)}


# The lumen task (tasks.lumen, train_lumen) is not a SphereTask: its rays start on centerlines.
# Default: the paper's best (Table 4), GEM-UNet with the tube prior; and, not in the paper, the
# ray-position channel and the boundary head (results/one_shot_lumen.md: the linear read-out of a
# ray's averaged encoding misses narrowings its own ray shows).
LUMEN_DEFAULT_GRAPH = "gem-unet"
LUMEN_DEFAULT_ENCODER = "conv-pos"
LUMEN_DEFAULT_HEAD = "boundary"
TASK_NAMES = (*TASKS, LUMEN)     # what `wof fit --task` accepts


def default_spec(task: SphereTask, *, level: int = DEFAULT_LEVEL, graph: str | None = None,
                 encoder: str | None = None, head: str | None = None) -> ModelSpec:
    """The ModelSpec `wof fit` builds for `task`: DEFAULTS[task.name] for every part not named,
    the boundary head's prior width always the task's."""
    defaults = DEFAULTS[task.name]
    return ModelSpec(graph or defaults.graph, encoder or defaults.encoder, task.n_outputs, level,
                     head=head or defaults.head, prior_width=defaults.prior_width)


def default_config(task: SphereTask, *, level: int = DEFAULT_LEVEL, seed: int = 0,
                   steps: int | None = None, intensity: bool | None = None, **changes: Any) -> FitConfig:
    """The FitConfig `wof fit` uses for `task`: appendix A.3 at `level`, with the task's defaults."""
    defaults = DEFAULTS[task.name]
    use_intensity = defaults.intensity if intensity is None else intensity
    return paper_config(task, level=level, seed=seed, steps=steps or defaults.steps,
                        **{"harmonic_mm": defaults.harmonic_mm, "warp_mm": defaults.warp_mm,
                           **(INTENSITY_DRAWS if use_intensity else {}), **changes})


class FitResult(NamedTuple):
    path: Path                 # the checkpoint written
    losses: list[float]        # per step, mm
    seconds: float


def fit_checkpoint(task_name: str, train_paths: Sequence[str | Path], out: str | Path, *,
                   graph: str | None = None, encoder: str | None = None, head: str | None = None,
                   level: int = DEFAULT_LEVEL,
                   steps: int | None = None, seed: int = 0, progress: bool = True,
                   mae_path: str | Path | None = None,
                   provenance: dict[str, Any] | None = None, **config_changes: Any) -> FitResult:
    """Fit task `task_name` on the annotated subject folders `train_paths`; write checkpoint `out`.

    Args:
        task_name: "pericardium" or "lv-myo".
        train_paths: subject folders with the task's masks and landmark.
        out: checkpoint file (written atomically; an existing file is replaced).
        graph, encoder, head: the network (default: DEFAULTS[task_name]).
        level: icosphere level of the template.
        steps: optimiser steps (default: the paper's 280).
        seed: initial weights and every augmented view.
        mae_path: for encoder "mae" / "mae-tuned", a pretrained MAE checkpoint to encode the rays
            with (`wof pretrain`'s or tools/make_mae_checkpoint.py's; default: the shipped one).
            Its weights go into the fit checkpoint, so prediction does not need the file.
        provenance: plain values stored under the record's "provenance" (e.g. the script and
            commit that made a shipped checkpoint).
        config_changes: any other FitConfig field.
    """
    if task_name == LUMEN:
        raise ValueError("task 'lumen': use fit_lumen_checkpoint (it takes a prior, not a head or encoder)")
    task = get_task(task_name)
    spec = default_spec(task, level=level, graph=graph, encoder=encoder, head=head)
    config = default_config(task, level=level, seed=seed, steps=steps, **config_changes)
    pretrained, training = None, {}
    if mae_path is not None:
        if not spec.encoder.startswith("mae"):
            raise ValueError(f"--mae {mae_path}: only with --encoder mae or mae-tuned (this fit's encoder "
                             f"is {spec.encoder})")
        spec, pretrained = spec_with_mae(spec, mae_path)
        training["mae"] = str(Path(mae_path).resolve())
    out = _checked_output_file(out, "--out")
    if not train_paths:
        raise ValueError("--train: name at least one annotated subject folder")
    subjects = [io.load_subject(p, require=[*task.structures, task.landmark]) for p in train_paths]
    with _step_bar(config.steps, task.name, "loss_mm", 2, progress) as advance:
        model, config, log = fit_model(task, subjects, spec, config, advance, pretrained=pretrained)
    return save_fit(out, task.name, spec.to_record(), config.to_record(), model, subjects, log,
                    provenance, **training)


def spec_with_mae(spec: ModelSpec, path: str | Path) -> tuple[ModelSpec, mae.SphereMAE]:
    """For `wof fit --mae`: `spec` naming the architecture of the MAE in checkpoint `path`, and that
    MAE in eval mode (build_model's `pretrained`). The architecture must be a registered config
    ("teach" or "paper"): the fit checkpoint names it, and load_fitted rebuilds the encoder from
    that name before the fit's weights go in."""
    record = mae.read_checkpoint(path)                  # names the file if it is not an MAE's
    try:
        pretrained = mae.load_mae(path, str(record.get("config_name")))
    except ValueError as err:
        raise ValueError(f"--mae {path}: {err}") from None
    return replace(spec, mae_config=pretrained.config.name), pretrained


def fit_lumen_checkpoint(train_paths: Sequence[str | Path], out: str | Path, *, graph: str | None = None,
                         encoder: str | None = None, head: str | None = None,
                         prior: str | None = None, vessels: Sequence[str] | None = None,
                         steps: int | None = None, seed: int = 0, progress: bool = True,
                         provenance: dict[str, Any] | None = None, **config_changes: Any) -> FitResult:
    """`wof fit --task lumen`: fit a tube model on the annotated vessels of `train_paths`.

    Args:
        train_paths: subject folders with masks/lumen.nii.gz and centerlines.json.
        out: checkpoint file (written atomically).
        graph: "gat", "gem-cnn" or "gem-unet" (default LUMEN_DEFAULT_GRAPH).
        encoder, head: train_lumen.build_lumen_model's (default LUMEN_DEFAULT_ENCODER, _HEAD).
        prior: "tube" or "cylinder" (default tube).
        vessels: train only on the vessels of these names (one name: the paper's "CL"); default
            every vessel of every subject ("Pat").
        steps, seed, config_changes: LumenFitConfig fields (default: the paper's schedule).
        provenance: plain values stored under the record's "provenance".
    """
    spec = {"graph": graph or LUMEN_DEFAULT_GRAPH, "encoder": encoder or LUMEN_DEFAULT_ENCODER,
            "head": head or LUMEN_DEFAULT_HEAD, "prior_width": LUMEN_PRIOR_WIDTH,
            "evidence_stride": LUMEN_EVIDENCE_STRIDE}
    config = LumenFitConfig(**{"prior": prior or "tube", "seed": seed,
                               **({} if steps is None else {"steps": steps}), **config_changes})
    out = _checked_output_file(out, "--out")
    if not train_paths:
        raise ValueError("--train: name at least one annotated subject folder")
    subjects = [io.load_subject(p, require=[LUMEN, io.CENTERLINES]) for p in train_paths]
    training = [v for s in subjects for v in vessels_for_fit(s, config, vessels)]
    torch.manual_seed(config.seed)
    model = build_lumen_model(**spec).to(_device())
    with _step_bar(config.steps, LUMEN, "loss_mm2", 3, progress) as advance:
        log = fit_lumen(model, training, config, advance)
    return save_fit(out, LUMEN, spec, config.to_record(), model, subjects, log, provenance,
                    vessels=[v.name for v in training if not v.painted])


@contextmanager
def _step_bar(steps: int, task_name: str, loss_name: str, digits: int,
              progress: bool) -> Iterator[Callable[[int, float], None]]:
    """A tqdm bar over a fit's steps; yields the progress callback that shows each step's loss."""
    bar = tqdm(total=steps, desc=f"wof fit {task_name}", unit="step", disable=not progress)

    def advance(step: int, loss: float) -> None:
        bar.set_postfix({loss_name: f"{loss:.{digits}f}"}, refresh=False)
        bar.update()

    try:
        yield advance
    finally:
        bar.close()


def save_fit(out: Path, task_name: str, model_spec: dict[str, Any], config: dict[str, Any],
             model: SphereModel, subjects: Sequence[io.Subject], log: Any,
             provenance: dict[str, Any] | None, **training: Any) -> FitResult:
    """Write the fit checkpoint of a trained model (checkpoint.FORMATS["fit"]) atomically; `training`
    adds entries to its training record (e.g. the lumen's vessels)."""
    record = {"format": checkpoint.FORMATS["fit"], "task": task_name, "model_spec": model_spec,
              "config": config, "weights": model.cpu().state_dict(),
              "training": {"subjects": [str(s.path) for s in subjects], **training, "losses": log.losses,
                           "seconds": log.seconds, "torch": str(torch.__version__)},
              "provenance": dict(provenance or {})}
    return FitResult(checkpoint.save_checkpoint(record, out), log.losses, log.seconds)


def fit_model(task: SphereTask, subjects: Sequence[io.Subject], spec: ModelSpec, config: FitConfig,
              progress: Callable[[int, float], None] | None = None, *,
              pretrained: mae.SphereMAE | None = None) -> tuple[SphereModel, FitConfig, FitLog]:
    """Build the network of `spec` (weights seeded by config.seed; build_model's `pretrained` MAE,
    default the shipped one), train it on `subjects`, and read the prediction settings that come
    from the training scans (train.with_harmonic_degrees).

    Returns:
        The trained model (on _device()), the config to predict with, and the fit's log.
    """
    scans = [training_scan(s, task) for s in subjects]
    torch.manual_seed(config.seed)
    model = build_model(spec, pretrained=pretrained).to(_device())
    log = fit(model, task, scans, config, progress)
    return model, with_harmonic_degrees(task, scans, config), log


def shipped_fit(task_name: str) -> Path:
    """The fitted checkpoint shipped for `task_name` (wof_teach/checkpoints/fit_<task>.pt), made by
    tools/make_fit_checkpoints.py (tools/make_lumen_checkpoint.py for the lumen); its record's
    "provenance" says how it was made and measured."""
    if task_name not in TASK_NAMES:
        raise ValueError(f"task {task_name!r}: expected one of {sorted(TASK_NAMES)}")
    path = mae.CHECKPOINT_DIR / f"fit_{task_name}.pt"
    script = "tools/make_lumen_checkpoint.py" if task_name == LUMEN else "tools/make_fit_checkpoints.py"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no shipped checkpoint for task {task_name!r}; {script} makes it")
    return path


class FittedModel(NamedTuple):
    model: SphereModel
    task: SphereTask
    config: FitConfig
    record: dict[str, Any]


class LumenFitted(NamedTuple):
    model: SphereModel
    config: LumenFitConfig
    record: dict[str, Any]


def load_fitted(path: str | Path) -> FittedModel | LumenFitted:
    """The model, task and settings in a `wof fit` checkpoint (weights_only: no code runs): a
    FittedModel for the sphere tasks, a LumenFitted for the lumen."""
    record = checkpoint.read_checkpoint(path, "fit")
    if record.get("task") == LUMEN:
        try:
            model = build_lumen_model(**{"encoder": "conv", "head": "linear",     # fits from before
                                         **record["model_spec"]})               # the two options
            config = LumenFitConfig.from_record(record["config"])
            model.load_state_dict(record["weights"])
        except (KeyError, TypeError, ValueError, RuntimeError) as err:
            raise ValueError(f"{path}: a lumen fit checkpoint with unreadable settings ({err})") from None
        return LumenFitted(model.to(_device()).eval(), config, record)
    try:
        task = get_task(record["task"])
        spec = ModelSpec(**record["model_spec"])
        config = FitConfig.from_record(record["config"])
    except (KeyError, TypeError, ValueError) as err:
        raise ValueError(f"{path}: a fit checkpoint with unreadable settings ({err})") from None
    blank = None if spec.encoder.startswith("conv") else mae.SphereMAE(mae.get_config(spec.mae_config))
    model = build_model(spec, pretrained=blank)
    model.load_state_dict(record["weights"])
    return FittedModel(model.to(_device()).eval(), task, config, record)


def predict_folders(model_path: str | Path, subject_paths: Sequence[str | Path], out: str | Path, *,
                    formats: Sequence[str] = (".vtp",), overwrite: bool = False,
                    progress: bool = True) -> list[Path]:
    """Mesh every subject with a fitted model; write masks/ and meshes/ per subject into `out`.

    One subject goes straight into `out`; several go into out/<subject folder name>. The whole
    of `out` is built aside and renamed into place, so an error or an interruption leaves nothing.

    Returns:
        The subject output folders (inside `out`).
    """
    bad = [f for f in formats if f not in MESH_FORMATS]
    if bad:
        raise ValueError(f"--format {' '.join(bad)}: expected some of {' '.join(MESH_FORMATS)}")
    fitted = load_fitted(model_path)
    if not subject_paths:
        raise ValueError("--subject: name at least one subject folder")
    needs = io.CENTERLINES if isinstance(fitted, LumenFitted) else fitted.task.landmark
    subjects = [io.load_subject(p, require=[needs]) for p in subject_paths]
    names = [Path(p).resolve().name for p in subject_paths]
    if len(set(names)) < len(names):
        raise ValueError(f"--subject: folder names repeat ({', '.join(names)}); each subject's output "
                         "folder is named after it")
    out = _checked_output_dir(out, overwrite)
    template = None if isinstance(fitted, LumenFitted) else icosphere(fitted.config.level)  # geometry cached on it
    with io.atomic_folder(out, overwrite=overwrite) as tmp:
        folders = []
        for subject, name in tqdm(list(zip(subjects, names)), desc="wof predict", unit="subject",
                                  disable=not progress or len(subjects) == 1):
            dest = tmp if len(subjects) == 1 else tmp / name
            (dest / io.MASKS_DIR).mkdir(parents=True)
            (dest / MESHES_DIR).mkdir()
            masks, surfaces = _predicted(fitted, subject, template)
            for structure, mask in masks.items():
                io.write_mask(dest / io.MASKS_DIR / f"{structure}{io.NIFTI_SUFFIX}", mask, subject.affine)
            for surface, mesh in surfaces.items():
                for suffix in formats:
                    write_mesh(mesh, dest / MESHES_DIR / f"{surface}{suffix}")
            folders.append(out if len(subjects) == 1 else out / name)
    return folders


def _predicted(fitted: FittedModel | LumenFitted, subject: io.Subject,
               template: Mesh | None) -> tuple[dict[str, Any], dict[str, Mesh]]:
    """The masks (structure -> (I, J, K) bool) and meshes (file stem -> world mm) to write for
    `subject`: the task's, or for the lumen one mask and a closed mesh per vessel (lumen_<vessel>)."""
    if isinstance(fitted, LumenFitted):
        result = predict_lumen(fitted.model, subject, fitted.config.prior, level=fitted.config.level)
        stems = _vessel_file_stems(list(result.surfaces))
        return {LUMEN: result.mask}, {stems[name]: capped(mesh) for name, mesh in result.surfaces.items()}
    result = predict(fitted.model, fitted.task, subject, fitted.config, template=template)
    return result.masks, result.surfaces


def _vessel_file_stems(names: Sequence[str]) -> dict[str, str]:
    """vessel name -> lumen_<name> with every character but letters, digits, '-' and '_' as '_'
    (a name from centerlines.json may hold '/' or spaces); repeats get _2, _3, .."""
    stems: dict[str, str] = {}
    for name in names:
        stem = f"{LUMEN}_" + "".join(c if c.isascii() and (c.isalnum() or c in "-_") else "_" for c in name)
        base, k = stem, 2
        while stem in stems.values():
            stem, k = f"{base}_{k}", k + 1
        stems[name] = stem
    return stems


def _device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def _checked_output_file(path: str | Path, what: str) -> Path:
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{what} {path}: is a folder; name the file to write (e.g. {path / 'model.pt'})")
    parent = Path(os.path.abspath(path)).parent
    existing = next(p for p in (parent, *parent.parents) if p.exists())
    if not existing.is_dir():
        raise ValueError(f"{what} {path}: {existing} is a file, not a folder")
    if not os.access(existing, os.W_OK):
        raise ValueError(f"{what} {path}: cannot write into {existing} (permission denied)")
    return path


def _checked_output_dir(path: str | Path, overwrite: bool) -> Path:
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"--out {path}: exists and is a file; name a folder to write")
    if path.exists() and not overwrite:
        raise ValueError(f"--out {path}: exists; pass --overwrite to replace it, or name a new folder")
    _checked_output_file(path, "--out")
    return path
