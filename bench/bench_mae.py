"""Benchmark: spherical MAE speed on CPU, teach beside paper config, icosphere-4 (2562 rays x 256).

Times three calls per config: the encoder embedding every ray (fine-tuning input), a masked
forward (95% hidden: 128 visible tokens, all 2562 decoded) and a masked training step (forward,
backward, AdamW), at batch 1. Medians of --repeat calls after a warm-up; tokens/s counts rays.

    .venv/bin/python bench/bench_mae.py [--repeat 5] [--threads 2]
"""

from __future__ import annotations

import argparse

import torch
from timing import median_ms

from wof_teach import mae
from wof_teach.priors import icosphere


def timings(name: str, repeat: int) -> dict[str, float]:
    """ms per call of embed, masked forward and training step for config `name`."""
    torch.manual_seed(0)
    model = mae.SphereMAE(mae.get_config(name))
    d = icosphere(4).sphere.directions
    rays = torch.rand(1, len(d), model.config.n_samples) * 2 - 1                  # (1, R, S)
    masking = mae.random_masking(1, len(d), 0.95, torch.Generator().manual_seed(0))
    optimiser = torch.optim.AdamW(model.parameters(), lr=1e-4)

    def step() -> None:
        loss = mae.masked_mse(model(rays, d, masking.visible_ids), rays, masking.hidden)
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()

    with torch.no_grad():
        embed = median_ms(lambda: model.embed(rays[0], d), repeat)
        forward = median_ms(lambda: model(rays, d, masking.visible_ids), repeat)
    return {"embed": embed, "masked forward": forward, "train step": median_ms(step, repeat)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rays = icosphere(4).sphere.directions.shape[0]
    results = {name: timings(name, args.repeat) for name in ("teach", "paper")}
    print(f"{'call (batch 1, 2562 rays)':28s}" + "".join(f"{n:>22s}" for n in results))
    for call in results["teach"]:
        cells = "".join(f"{results[n][call]:9.0f} ms {rays / results[n][call] * 1e3:7.0f} tok/s" for n in results)
        print(f"{call:28s}{cells}")


if __name__ == "__main__":
    main()
