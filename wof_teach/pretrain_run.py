"""`wof pretrain` as one library call: pretraining from subject folders, on one process or many.

Chapter "Spherical MAE". `pretrain_folders` owns the run's configuration (a preset of
pretrain.preset with the changes asked for), the process group under torchrun, the scans, the
model and the checkpoint; the command only parses its arguments and prints the result.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, NamedTuple, Sequence

import torch
import torch.distributed as dist

from wof_teach import mae, pretrain


class PretrainRun(NamedTuple):
    """What a pretraining run did, for the command's last line."""

    log: pretrain.PretrainLog
    config_name: str           # the MAE preset (mae.get_config)
    config: pretrain.PretrainConfig
    n_subjects: int
    rank: int                  # this process's rank (0 without torchrun)


def pretrain_folders(data: Sequence[str | Path], out: str | Path, config_name: str = "teach", *,
                     resume: bool = False, save_every: int = 100, progress: bool = True,
                     **changes: Any) -> PretrainRun:
    """What `wof pretrain` runs: an MAE of preset `config_name` (with `changes`, PretrainConfig
    fields) pretrained on every subject folder under `data`, written to `out`.

    Under torchrun every process calls this; it joins the process group (NCCL with GPUs, gloo
    without), trains its share (`pretrain.fit_mae`) and leaves the group, also on an error.
    """
    if save_every < 1:
        raise ValueError(f"save_every must be at least 1, got {save_every}")
    folders = pretrain.subject_folders(data)
    config_name = mae.get_config(config_name).name
    config = pretrain.preset(config_name, len(folders), **changes)
    rank, device = start_distributed()
    try:
        sources = pretrain.load_sources(folders, device=device)
        torch.manual_seed(config.seed)
        model = mae.SphereMAE(mae.get_config(config_name)).to(device)
        log = pretrain.fit_mae(model, sources, config, out, resume=resume, save_every=save_every,
                               progress=progress)
    finally:
        if dist.is_initialized():
            dist.destroy_process_group()
    return PretrainRun(log, config_name, config, len(sources), rank)


def start_distributed() -> tuple[int, torch.device]:
    """Join torchrun's process group when there is one: (rank, this process's device)."""
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        return 0, torch.device("cpu")
    gpus = torch.cuda.is_available()
    device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0"))) if gpus else torch.device("cpu")
    if gpus:
        torch.cuda.set_device(device)
    dist.init_process_group(backend="nccl" if gpus else "gloo")
    return dist.get_rank(), device
