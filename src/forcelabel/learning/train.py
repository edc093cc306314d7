"""Stage 8 (rule ``train_model``, ``forcelabel train``): train the force-aware cVAE on the
points shards (docs/method.md 8).

Adam from ``train.learning_rate`` (L2 penalty ``train.weight_decay``, ContactGen's
reg_coef; the rate follows ``train.lr_schedule``, :func:`learning_rate`) for
``train.epochs`` epochs of batches of ``train.batch_size`` training
samples (objects held out by :func:`forcelabel.learning.dataset.split_objects` are never seen),
with the loss of :mod:`forcelabel.learning.model.losses`. It
runs on the GPU when torch sees one, on the CPU otherwise.

Outputs (``out_dir``, written when training ends):

- ``model.pt``: the weights, the model's hyperparameters, the force classes, the
  split and the settings (everything :mod:`forcelabel.learning.predict` needs);
- ``config.json``: the settings it trained with (train and points sections,
  defaults filled in, the epochs it ran, gravity, mass), the split and the epoch whose
  weights model.pt holds (``best_epoch``);
- ``metrics.json``: a record per epoch: the train, validation (``val_``) and
  held-out (``test_``) losses and their terms, the KL weight and learning rate, the
  seconds the epoch took;
- ``loss.png``: the loss curves.

Validation and early stopping. ``train.validation_fraction`` of the training objects
(:func:`forcelabel.learning.dataset.validation_split`) are kept out of training; their
loss each epoch is the validation loss. With ``train.early_stopping_patience`` the run
stops once that many epochs have passed without a validation loss below the best by
``train.early_stopping_min_delta``, and model.pt holds the best epoch's weights. The
held-out objects are only evaluated, never chosen by.

Resuming. After every epoch the whole training state (weights, optimiser, metrics,
the torch / numpy / python RNG states) is saved atomically to ``state_path``. Each
epoch's randomness is drawn from (seed, epoch) alone: its item order, its
augmentation angles, and the torch generator (latent draws), reseeded at the
epoch's start. An interrupted run started again with the same command resumes
after its last completed epoch and ends with the same numbers as an uninterrupted
run (on the same device and thread count: float sums are not associative across
them). A state of other data or settings (a fingerprint of both) is ignored; the
state file is removed once the outputs are written.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import random
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from forcelabel.config import Settings, TrainModelSettings, TrainSettings
from forcelabel.files import atomic_path, write_json_atomic
from forcelabel.learning.dataset import (
    PointsDataset,
    batches,
    force_values,
    load_batch,
    scan,
    shard_paths,
    split_objects,
    validation_split,
)
from forcelabel.learning.model.cvae import ForceCVAE, ModelSpec
from forcelabel.learning.model.losses import kl_weight, total_loss
from forcelabel.learning.points import class_values, fit_force_edges, force_bin_edges

log = logging.getLogger(__name__)

MODEL_FILE = "model.pt"
CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.json"
CURVE_FILE = "loss.png"
OUTPUTS = (MODEL_FILE, CONFIG_FILE, METRICS_FILE, CURVE_FILE)
#: What a model.pt says it is (:func:`checkpoint`); :func:`forcelabel.learning.predict.load_model` checks it.
MODEL_FORMAT = "forcelabel.model/1"


class ModelFileError(ValueError):
    """A model or training-state file that cannot be loaded: torn, not a forcelabel
    model, or holding pickled objects (code) beside its weights. ``path`` names it,
    ``cause`` says why; the command line prints ``PATH: CAUSE`` (exit 2)."""

    def __init__(self, path, cause: str):
        super().__init__(f"{path}: {cause}")
        self.path = str(path)
        self.cause = cause


def load_weights(path, map_location=None) -> dict:
    """``torch.load`` of a file saved by :func:`save_state` or :func:`write_outputs`,
    weights only (``weights_only=True``: tensors, dicts, lists, tuples, numbers,
    strings), so that a file from someone else cannot run code as it loads.
    Raises :class:`ModelFileError` for a file that holds anything else, is torn or
    is not a dict; FileNotFoundError (and the like) for a missing one."""
    import pickle
    import re

    only = "forcelabel loads a model file as weights only (tensors, dicts, lists, numbers, strings)"
    try:
        obj = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as err:
        text = str(err)
        found = re.search(r"GLOBAL ([\w.]+)", text)
        if found:
            cause = f"refused: it holds a pickled Python object ({found[1]}), which could run code as it loads; " + only
        else:
            detail = re.search(r"WeightsUnpickler error:\s*(.+)", text)
            what = detail[1].strip() if detail else "unpickling error"
            cause = f"refused: not loadable as weights only ({what}); {only}"
        raise ModelFileError(path, cause) from None
    except (RuntimeError, EOFError) as err:
        first = str(err).splitlines()[0].split(". ")[0] if str(err) else "the file ends early"
        raise ModelFileError(path, f"unreadable model file ({type(err).__name__}: {first})") from None
    if not isinstance(obj, dict):
        raise ModelFileError(path, f"not a forcelabel model file (it holds a {type(obj).__name__}, not a dict)")
    return obj


def epoch_seed(seed: int, epoch: int) -> int:
    """The seed of an epoch's torch generator, from (seed, epoch) alone."""
    return int(np.random.SeedSequence([seed, epoch]).generate_state(1)[0])


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)


def rng_states() -> dict:
    """The RNG states as plain values (numpy's key as a list), loadable weights only."""
    name, key, pos, has_gauss, cached = np.random.get_state()
    numpy_state = [name, key.tolist(), int(pos), int(has_gauss), float(cached)]
    state = {"python": random.getstate(), "numpy": numpy_state, "torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_states(state: dict) -> None:
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    name, key, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((name, np.asarray(key, dtype=np.uint32), pos, has_gauss, cached))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def default_device() -> torch.device:
    """The GPU when torch sees one, else the CPU."""
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def resolved_settings(settings: Settings, epochs: int | None = None) -> Settings:
    """The settings of a run: ``settings`` with ``train.epochs`` set to ``epochs`` if given."""
    if epochs is None:
        return settings
    return settings.updated({"train": {"epochs": int(epochs)}})


def model_spec(model: TrainModelSettings, n_classes: int, n_parts: int = 16) -> ModelSpec:
    """The network's hyperparameters: ``train.model``, ``n_classes`` force classes and
    ``n_parts`` hand parts."""
    return ModelSpec(
        n_parts=n_parts,
        n_force_classes=n_classes,
        hidden=int(model.hidden),
        latent=int(model.latent),
        neurons=int(model.neurons),
        sa_points=[int(v) for v in model.sa_points],
        sa_radius_m=[float(v) for v in model.sa_radius_m],
        sa_neighbours=[int(v) for v in model.sa_neighbours],
    )


def fingerprint(paths: list[str], payload: dict) -> str:
    """sha256 of the shard files' bytes and of the settings: what a run depends on."""
    h = hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode())
    for p in paths:
        h.update(Path(p).name.encode())
        h.update(hashlib.sha256(Path(p).read_bytes()).digest())
    return h.hexdigest()


def force_edges(train_settings: TrainSettings, train_entries) -> np.ndarray:
    """The force classes' bin edges (N) of a run (``train.force_edges``): fitted to the
    training split's point forces (:func:`forcelabel.learning.points.fit_force_edges`), or fixed."""
    n_classes = int(train_settings.force_classes)
    if train_settings.force_edges == "fitted":
        return fit_force_edges(force_values(train_entries), n_classes, float(train_settings.force_edges_sigmas))
    lo, hi = train_settings.force_fixed_edges_n
    return force_bin_edges(float(lo), float(hi), n_classes)


class Setup:
    """Everything a run builds from its data and settings, before any epoch.

    ``settings``: the run's (the train and points sections, gravity and the object
    mass are read), with ``train.epochs`` replaced by ``epochs`` if given; ``device``
    a torch device (None: the GPU when torch sees one).
    """

    def __init__(self, points, settings: Settings, epochs: int | None = None, device=None):
        self.settings = resolved_settings(settings, epochs)
        self.train = self.settings.train
        self.points_settings = self.settings.points
        self.contact_threshold = float(self.points_settings.contact_threshold)
        self.paths = shard_paths(points)
        if not self.paths:
            raise ValueError(f"no points shards in {points}")
        entries = scan(self.paths)
        self.train_objects, self.test_objects = split_objects(
            [e.object_id for e in entries], self.train.test_fraction, self.train.split_seed, self.train.test_objects
        )
        self.train_objects, self.validation_objects = validation_split(
            self.train_objects, float(self.train.validation_fraction), self.train.split_seed)
        if self.train.early_stopping_patience is not None and not self.validation_objects:
            raise ValueError("train.early_stopping_patience needs validation objects: set train.validation_fraction "
                             f"above 0 (with at least 3 training objects; there are {len(self.train_objects)})")
        # the split is of every object; flagged labels are then left out (train.drop_flagged)
        self.n_flagged = sum(e.flagged for e in entries)
        if self.train.drop_flagged:
            entries = [e for e in entries if not e.flagged]
        self.train_entries = [e for e in entries if e.object_id in self.train_objects]
        self.test_entries = [e for e in entries if e.object_id in self.test_objects]
        self.validation_entries = [e for e in entries if e.object_id in self.validation_objects]
        if not self.train_entries:
            raise ValueError("no training samples (every object is held out?)")
        self.edges = force_edges(self.train, self.train_entries)
        self.class_values = class_values(self.edges)
        self.spec = model_spec(self.train.model, len(self.class_values))
        self.gravity = list(self.settings.world.gravity_m_s2)
        self.mass = float(self.settings.decompose.object_mass_kg)
        self.device = torch.device(device) if device is not None else default_device()
        seed = int(self.train.seed)
        self.train_ds = PointsDataset(self.train_entries, self.train.rotation, self.train.rotation_deg, seed,
                                      tilt_deg=float(self.train.tilt_deg),
                                      edges=self.edges)
        self.test_ds = PointsDataset(self.test_entries, "none", 0.0, seed, edges=self.edges)
        self.validation_ds = PointsDataset(self.validation_entries, "none", 0.0, seed, edges=self.edges)
        self.n_batches = math.ceil(len(self.train_ds) / int(self.train.batch_size))
        self.total_steps = self.n_batches * int(self.train.epochs)
        self.fingerprint = fingerprint(
            self.paths,
            {"train": self.train.as_dict(), "points": self.points_settings.as_dict(), "gravity": self.gravity,
             "mass": self.mass, "device": self.device.type},
        )

    def split(self) -> dict:
        return {
            "train_objects": self.train_objects,
            "test_objects": self.test_objects,
            "train_samples": [e.sample_id for e in self.train_entries],
            "test_samples": [e.sample_id for e in self.test_entries],
            "validation_objects": self.validation_objects,
            "validation_samples": [e.sample_id for e in self.validation_entries],
        }

    def build(self) -> tuple[ForceCVAE, torch.optim.Optimizer]:
        seed_everything(int(self.train.seed))
        model = ForceCVAE(self.spec, torch.tensor(self.class_values)).to(self.device)
        opt = torch.optim.Adam(
            model.parameters(), lr=float(self.train.learning_rate), weight_decay=float(self.train.weight_decay)
        )
        return model, opt


def learning_rate(step: int, total_steps: int, base: float, schedule: str, final_fraction: float) -> float:
    """The learning rate of optimiser step ``step`` of ``total_steps``.

    ``constant``: ``base`` throughout. ``cosine``: from ``base`` at step 0 down to
    ``final_fraction * base`` at the last step along half a cosine, so that the
    weights of the last epoch are those of a settled run, not of one step of a
    noisy walk at the full rate. A function of the step alone: a resumed run
    continues the same schedule.
    """
    if schedule == "constant" or total_steps <= 1:
        return float(base)
    final = final_fraction * base
    t = min(max(step / (total_steps - 1), 0.0), 1.0)
    return float(final + (base - final) * 0.5 * (1.0 + math.cos(math.pi * t)))


def run_epoch(setup: Setup, model, opt, epoch: int, bar=None) -> dict:
    """One training epoch, then the loss on the held-out objects; the epoch's record.

    ``bar``: the run's progress bar (tqdm, one step a batch over every epoch), or None."""
    s = setup.train
    t0 = time.perf_counter()
    seed = int(s.seed)
    torch.manual_seed(epoch_seed(seed, epoch))
    setup.train_ds.set_epoch(epoch)
    model.train()
    sums: dict[str, float] = {}
    n_seen = 0
    order = batches(len(setup.train_ds), int(s.batch_size), seed, epoch)
    for k, idx in enumerate(order):
        batch = load_batch(setup.train_ds, idx, setup.device)
        step = epoch * setup.n_batches + k
        w_kl = kl_weight(step, setup.total_steps, float(s.kl_min), float(s.kl_max))
        out = model(batch["xyz"], batch["normals"], batch["gravity"], batch["contact"], batch["part"],
                    batch["force_class"])
        loss, terms = total_loss(out, batch, s, w_kl, setup.mass, setup.contact_threshold)
        lr = learning_rate(step, setup.total_steps, float(s.learning_rate), s.lr_schedule,
                           float(s.lr_final_fraction))
        for group in opt.param_groups:
            group["lr"] = lr
        terms["lr"] = lr
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if s.grad_clip:
            torch.nn.utils.clip_grad_norm_(model.parameters(), float(s.grad_clip))
        opt.step()
        for name, v in terms.items():
            sums[name] = sums.get(name, 0.0) + v * len(idx)
        n_seen += len(idx)
        if bar is not None:
            bar.set_postfix_str(f"epoch {epoch + 1}/{s.epochs}, loss {terms['loss']:.4g}", refresh=False)
            bar.update(1)
    record = {"epoch": epoch + 1}
    record.update({f"train_{k}": v / n_seen for k, v in sums.items()})
    record.update({f"val_{k}": v for k, v in split_losses(setup, model, setup.validation_ds,
                                                          record["train_w_kl"]).items()})
    record.update({f"test_{k}": v for k, v in split_losses(setup, model, setup.test_ds, record["train_w_kl"]).items()})
    record["seconds"] = time.perf_counter() - t0
    return record


@torch.no_grad()
def split_losses(setup: Setup, model, dataset: PointsDataset, w_kl: float) -> dict[str, float]:
    """The loss terms on the samples of ``dataset`` (the validation or the held-out
    objects; eval mode, no augmentation; empty if it has none). The posterior draws
    come from a generator seeded by ``train.seed`` alone, apart from the run's own, so
    that the same weights give the same losses (epochs compare; early stopping sees
    the weights, not the draw)."""
    if len(dataset) == 0:
        return {}
    model.eval()
    sums: dict[str, float] = {}
    n = 0
    with torch.random.fork_rng(devices=[setup.device] if setup.device.type == "cuda" else []):
        torch.manual_seed(int(setup.train.seed))
        for idx in batches(len(dataset), int(setup.train.batch_size), 0, 0, shuffle=False):
            batch = load_batch(dataset, idx, setup.device)
            out = model(batch["xyz"], batch["normals"], batch["gravity"], batch["contact"], batch["part"],
                        batch["force_class"])
            _, terms = total_loss(out, batch, setup.train, w_kl, setup.mass, setup.contact_threshold)
            for k, v in terms.items():
                sums[k] = sums.get(k, 0.0) + v * len(idx)
            n += len(idx)
    sums.pop("w_kl", None)
    return {k: v / n for k, v in sums.items()}


@dataclass
class Best:
    """Early stopping's record: the epoch (1-based; 0: none yet) of the least validation
    loss so far, that loss, and the model's weights then (on the CPU)."""

    epoch: int = 0
    loss: float = math.inf
    weights: dict | None = None

    def after(self, record: dict, model, min_delta: float) -> "Best":
        """This record, or the epoch of ``record`` if its validation loss is below this
        one's by more than ``min_delta``."""
        loss = record.get("val_loss")
        if loss is None or not loss < self.loss - min_delta:
            return self
        weights = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
        return Best(int(record["epoch"]), float(loss), weights)


def stopped(best: Best, epochs_done: int, patience: int | None) -> bool:
    """Whether early stopping ends the run after ``epochs_done`` epochs: ``patience``
    epochs have passed since the best validation loss (never with patience None)."""
    return patience is not None and best.epoch > 0 and epochs_done - best.epoch >= patience


def save_state(path: Path, setup: Setup, model, opt, epoch: int, metrics: list, best: Best | None = None) -> None:
    best = best or Best()
    state = {
        "fingerprint": setup.fingerprint,
        "epoch": epoch,
        "model": model.state_dict(),
        "optimizer": opt.state_dict(),
        "metrics": metrics,
        "rng": rng_states(),
        "best": {"epoch": best.epoch, "loss": best.loss, "weights": best.weights},
    }
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def load_state(path: Path, setup: Setup, model, opt) -> tuple[int, list, Best]:
    """(epochs done, metrics, early stopping's best) of a matching saved state, else (0, [], Best())."""
    if not path.exists():
        return 0, [], Best()
    try:
        # on the CPU: the RNG states must stay CPU tensors; the weights and the
        # optimiser's moments move to the model's device as they are loaded
        state = load_weights(path, map_location="cpu")
    except ModelFileError as err:  # a torn or foreign file: start again
        log.warning("ignoring the training state %s", err)
        return 0, [], Best()
    if state.get("fingerprint") != setup.fingerprint:
        log.info("training state %s is of other data or settings: starting afresh", path)
        return 0, [], Best()
    model.load_state_dict(state["model"])
    opt.load_state_dict(state["optimizer"])
    set_rng_states(state["rng"])
    log.info("resuming after epoch %d of %d", state["epoch"], setup.train.epochs)
    best = state.get("best") or {}
    best = Best(int(best.get("epoch", 0)), float(best.get("loss", math.inf)), best.get("weights"))
    return int(state["epoch"]), list(state["metrics"]), best


def train(
    points,
    out_dir,
    settings: Settings,
    state_path=None,
    epochs: int | None = None,
    device=None,
    progress: bool = False,
    stop_after: int | None = None,
    snapshot: bool = False,
) -> list[dict] | None:
    """Train, resuming from ``state_path`` if it holds a matching state; write the outputs.

    ``settings``: the run's (:class:`Setup`), with ``train.epochs`` replaced by
    ``epochs`` if given.

    ``snapshot`` writes the outputs of the state as it is, without training and
    leaving the state in place (a run in progress goes on): the best epoch's weights
    so far under early stopping, else the last epoch's. Raises ValueError where
    ``state_path`` holds no state of this run.

    ``stop_after`` ends the run after that many epochs of this call without writing
    the outputs (as an interruption would; for tests). Returns the per-epoch metrics,
    or None when stopped early.
    """
    out_dir = Path(out_dir)
    setup = Setup(points, settings, epochs, device)
    state_path = Path(state_path) if state_path is not None else out_dir / "train_state.pt"
    log.info(
        "training on %d samples of %s, holding out %d of %s; %d epochs of %d batches on %s",
        len(setup.train_entries), setup.train_objects, len(setup.test_entries), setup.test_objects,
        setup.train.epochs, setup.n_batches, setup.device,
    )
    if setup.n_flagged:
        log.info("%d samples' labels are flagged by the sanity checks: %s (train.drop_flagged)",
                 setup.n_flagged, "left out" if setup.train.drop_flagged else "kept")
    model, opt = setup.build()
    start, metrics, best = load_state(state_path, setup, model, opt)
    patience = setup.train.early_stopping_patience
    if snapshot:
        if not start:
            raise ValueError(f"{state_path}: no training state of this run (its data, settings and epochs) to snapshot")
        if patience is not None and best.weights is not None:
            model.load_state_dict(best.weights)
        write_outputs(out_dir, setup, model, metrics, best if patience is not None else None)
        log.info("snapshot of epoch %d of %d written to %s", start, setup.train.epochs, out_dir)
        return metrics
    min_delta = float(setup.train.early_stopping_min_delta)
    done = 0
    bar = progress_bar(setup, start) if progress else None
    try:
        for epoch in range(start, int(setup.train.epochs)):
            if stopped(best, epoch, patience):
                break
            record = run_epoch(setup, model, opt, epoch, bar)
            metrics.append(record)
            if patience is not None:
                best = best.after(record, model, min_delta)
            save_state(state_path, setup, model, opt, epoch + 1, metrics, best)
            log.info("%s", epoch_line(record, int(setup.train.epochs)))
            log.debug("epoch %d: %s", epoch + 1, ", ".join(f"{k} {v:.4g}" for k, v in record.items() if k != "epoch"))
            done += 1
            if stopped(best, epoch + 1, patience):
                log.info("early stop after epoch %d: no validation loss below %.4g (epoch %d) for %d epochs; "
                         "keeping epoch %d's weights", epoch + 1, best.loss, best.epoch, patience, best.epoch)
                break
            if stop_after is not None and done >= stop_after and epoch + 1 < int(setup.train.epochs):
                return None
    finally:
        if bar is not None:
            bar.close()
    if patience is not None and best.weights is not None:
        model.load_state_dict(best.weights)
    write_outputs(out_dir, setup, model, metrics, best if patience is not None else None)
    if state_path.exists():
        state_path.unlink()
    return metrics


def progress_bar(setup: Setup, start_epoch: int):
    """One tqdm bar over the whole run, a step a batch (epochs x batches), starting at
    the resumed epoch; one short line (the epoch and loss in its postfix)."""
    from tqdm import tqdm

    per_epoch = int(setup.n_batches)
    return tqdm(total=int(setup.train.epochs) * per_epoch, initial=start_epoch * per_epoch, desc="train",
                unit="batch", ncols=100, mininterval=1.0)


def epoch_line(record: dict, epochs: int) -> str:
    """An epoch's one log line: its train, validation (what early stopping watches) and
    test loss and seconds (every term of it is in metrics.json and loss.png)."""
    val, test = record.get("val_loss"), record.get("test_loss")
    return (f"epoch {record['epoch']}/{epochs}: train loss {record['train_loss']:.4g}"
            + (f", validation loss {val:.4g}" if val is not None else "")
            + (f", test loss {test:.4g}" if test is not None else "") + f", {record['seconds']:.1f} s")


def checkpoint(setup: Setup, model) -> dict:
    """What model.pt holds, plain data only (tensors, dicts, lists, numbers, strings):
    the weights (on the CPU), the hyperparameters, the force classes, the split, the
    train and points settings, gravity, the object mass and the run's fingerprint."""
    return {
        "format": MODEL_FORMAT,
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "spec": setup.spec.to_dict(),
        "class_values": setup.class_values.tolist(),
        "force_bin_edges": setup.edges.tolist(),
        "split": setup.split(),
        "train": setup.train.as_dict(),
        "points": setup.points_settings.as_dict(),
        "gravity_m_s2": setup.gravity,
        "object_mass_kg": setup.mass,
        "fingerprint": setup.fingerprint,
    }


def write_outputs(out_dir: Path, setup: Setup, model, metrics: list[dict], best: Best | None = None) -> None:
    """model.pt, config.json (with the epochs run and, under early stopping, the epoch
    whose weights model.pt holds), metrics.json and loss.png."""
    out_dir.mkdir(parents=True, exist_ok=True)
    with atomic_path(out_dir / MODEL_FILE) as tmp:
        torch.save(checkpoint(setup, model), tmp)
    write_json_atomic(
        out_dir / CONFIG_FILE,
        {
            "train": setup.train.as_dict(),
            "points": setup.points_settings.as_dict(),
            "world": {"gravity_m_s2": setup.gravity},
            "object_mass_kg": setup.mass,
            "force_bin_edges": setup.edges.tolist(),
            "split": setup.split(),
            "shards": [Path(p).name for p in setup.paths],
            "device": setup.device.type,
            "epochs_run": len(metrics),
            "best_epoch": best.epoch if best is not None else len(metrics),
        },
    )
    write_json_atomic(out_dir / METRICS_FILE, metrics)
    plot_losses(metrics, out_dir / CURVE_FILE, best.epoch if best is not None else None)


#: The loss terms the curves show, in order (metrics.json's keys without their split prefix).
CURVE_TERMS = ("loss", "contact", "part", "force", "part_force", "stability", "kl_contact", "kl_part", "kl_force", "lr")


def loss_figure(metrics: list[dict], best_epoch: int | None = None):
    """The learning curves, a matplotlib Figure (Agg, no pyplot): one panel per term of
    :data:`CURVE_TERMS`, each split that has it (train, validation, held out) per epoch,
    log scale; ``best_epoch`` (the weights kept) marked."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    epochs = [m["epoch"] for m in metrics]
    cols = math.ceil(len(CURVE_TERMS) / 2)
    fig = Figure(figsize=(3.2 * cols, 5.6))
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, cols, sharex=True)
    for ax, term in zip(axes.flat, CURVE_TERMS):
        for split, line, label in (("train", "-", "train"), ("val", ":", "validation"), ("test", "--", "held out")):
            ys = [m.get(f"{split}_{term}") for m in metrics]
            if any(y is not None for y in ys):
                ax.plot(epochs, [np.nan if y is None else max(y, 1e-12) for y in ys], line, label=label)
        if best_epoch:
            ax.axvline(best_epoch, color="#999999", lw=0.8)
        ax.set_title(term)
        ax.set_yscale("log")
        ax.grid(True, alpha=0.3)
    axes.flat[0].legend(fontsize=7)
    for ax in axes[1]:
        ax.set_xlabel("epoch")
    fig.tight_layout()
    return fig


def plot_losses(metrics: list[dict], path: Path, best_epoch: int | None = None) -> None:
    """The learning curves (:func:`loss_figure`) as a PNG at ``path``."""
    with atomic_path(path) as tmp:
        loss_figure(metrics, best_epoch).savefig(tmp, format="png", dpi=100, metadata={"Software": None})


def run_train(points, out_dir, settings: Settings, state_path=None, epochs=None, threads=None, progress=True,
              device=None, snapshot: bool = False) -> list[dict] | None:
    """Edge of the stage: set the thread count and train on ``device`` (a torch device
    name; None: the GPU when torch sees one), or write a ``snapshot`` of the state."""
    if threads:
        torch.set_num_threads(int(threads))
    return train(points, out_dir, settings, state_path=state_path, epochs=epochs, progress=progress, device=device,
                 snapshot=snapshot)
