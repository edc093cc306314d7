"""Seconds per training step and memory of the force-aware cVAE, on a run's points shards.

Builds the run's training setup (:class:`forcelabel.learning.train.Setup`: its split,
force classes and model, the config's batch size), then times, on each device given
(the CPU with ``--threads`` torch threads; the GPU when torch sees one):

- loading a batch alone (the baseline: what a step costs without the model);
- a whole training step (load, forward, loss, backward, Adam);

over ``--steps`` steps after ``--warmup``, and prints seconds a step, the loading's
share, the steps of an epoch and what ``train.epochs`` epochs would take, and the
process's peak memory (and the GPU's peak allocation).

    python bench/train_speed.py --points results/demo-large/labels/points [--steps 10] [--threads 2]
"""

from __future__ import annotations

import argparse
import resource
import time

import numpy as np
import torch

from forcelabel.config import default_settings, load_settings
from forcelabel.learning.dataset import batches, load_batch
from forcelabel.learning.model.losses import kl_weight, total_loss
from forcelabel.learning.train import Setup


def time_steps(setup: Setup, device: torch.device, steps: int, warmup: int) -> tuple[float, float]:
    """(seconds a batch load, seconds a training step) on ``device``, medians."""
    setup.device = device
    model, opt = setup.build()
    s = setup.train
    order = list(batches(len(setup.train_ds), int(s.batch_size), int(s.seed), 0))
    load_s, step_s = [], []
    for k in range(warmup + steps):
        idx = order[k % len(order)]
        t0 = time.perf_counter()
        batch = load_batch(setup.train_ds, idx, device)
        t1 = time.perf_counter()
        out = model(batch["xyz"], batch["normals"], batch["gravity"], batch["contact"], batch["part"],
                    batch["force_class"])
        loss, _ = total_loss(out, batch, s, kl_weight(k, setup.total_steps, float(s.kl_min), float(s.kl_max)),
                             setup.mass, setup.contact_threshold)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if device.type == "cuda":
            torch.cuda.synchronize()
        t2 = time.perf_counter()
        if k >= warmup:
            load_s.append(t1 - t0)
            step_s.append(t2 - t0)
    return float(np.median(load_s)), float(np.median(step_s))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", required=True, help="points shards folder (results/labels/points)")
    ap.add_argument("--config", default=None, help="config file (default: config.yaml's defaults)")
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    settings = load_settings(args.config) if args.config else default_settings()
    setup = Setup(args.points, settings, device="cpu")
    epochs = int(setup.train.epochs)
    print(f"{len(setup.train_ds)} training samples of {len(setup.train_objects)} objects, batch "
          f"{setup.train.batch_size}: {setup.n_batches} steps an epoch, {epochs} epochs")
    devices = [torch.device("cpu")] + ([torch.device("cuda")] if torch.cuda.is_available() else [])
    print("| device | batch load s | step s | loading's share | epoch s | all epochs (min) |")
    print("|---|---|---|---|---|---|")
    for device in devices:
        if device.type == "cuda":
            torch.cuda.reset_peak_memory_stats()
        load_s, step_s = time_steps(setup, device, args.steps, args.warmup)
        name = f"cpu, {args.threads} threads" if device.type == "cpu" else torch.cuda.get_device_name()
        print(f"| {name} | {load_s:.3f} | {step_s:.3f} | {load_s / step_s:.2f} | {step_s * setup.n_batches:.1f} | "
              f"{step_s * setup.n_batches * epochs / 60:.1f} |")
        if device.type == "cuda":
            print(f"  GPU peak allocated: {torch.cuda.max_memory_allocated() / 2**20:.0f} MiB")
    print(f"process peak memory (RSS): {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB")


if __name__ == "__main__":
    main()
