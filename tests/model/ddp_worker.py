"""Run by tests/model/test_train.py under torchrun: 2 CPU processes (gloo) train 2 steps; each dumps its weights."""

import sys
from dataclasses import replace
from pathlib import Path

import torch
from safetensors.torch import save_file

from magvla_model.policy import MagVLAPolicy, NormStats
from magvla_model.presets import get_preset
from magvla_model.train import train


def main() -> None:
    ds, run = Path(sys.argv[1]), Path(sys.argv[2])
    torch.set_num_threads(1)
    preset = get_preset("cpu-tiny")
    cfg = replace(preset.train, steps=2, batch_size=8, micro_batch=2, eval_every=2, save_every=2, val_samples=4)
    rank = int(__import__("os").environ["RANK"])
    if rank == 0:  # the initial weights, for "training moved them"
        from magvla_model.train import _seed_of

        torch.manual_seed(_seed_of(cfg.seed, 0xC0FFEE))
        init = MagVLAPolicy(preset.policy, NormStats.identity())
        save_file(
            {n: p.detach().contiguous() for n, p in init.named_parameters() if p.requires_grad},
            str(run.parent / "init.safetensors"),
        )
    _, policy = train(ds, run, preset.policy, cfg)
    weights = {n: p.detach().contiguous() for n, p in policy.named_parameters() if p.requires_grad}
    save_file(weights, str(run.parent / f"rank{rank}.safetensors"))


if __name__ == "__main__":
    main()
