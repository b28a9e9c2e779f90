"""Train, validate and export the crack segmentation network (``crackfill train-segmentation``).

Loss
    Binary cross-entropy with the crack class weighted by :data:`POS_WEIGHT`, plus a soft Dice
    term over the batch. Crack pixels are 1-5 % of an image: cross-entropy alone settles on
    thin, faint predictions; Dice rewards the overlap of the whole crack whatever its share.
Schedule
    AdamW, learning rate warmed up over the first epoch, then cosine-annealed to 2 % of it.
Validation
    Every ``val_every`` epochs, on the whole validation images of each dataset (the split of
    :mod:`crackfill.segmodel.data`) and on ``sim_val_frames`` simulator frames per specimen
    rendered with seed ``seed + 1`` (poses and textures no training frame has), with
    :class:`crackfill.detect.evaluate.PooledScores`. The best checkpoint is the one with the
    highest mean F1 (2 px) over :data:`SELECTION_DATASETS`.
    The exported threshold is the one of a grid that maximises that mean on the validation
    split, so validation scores at that threshold are slightly optimistic; it is reported.
Outputs (in ``out``)
    ``last.pt`` (network, optimiser, epoch, random state; ``resume=True`` goes on from it),
    ``best.pt``, ``crack_seg.onnx`` with its sidecar ``crack_seg.json`` (see
    :mod:`crackfill.detect._onnx`) and ``training.json`` (settings, history, final metrics).
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from skimage.morphology import remove_small_holes
from torch.nn import functional as F

from crackfill.detect.evaluate import PooledScores
from crackfill.errors import CrackfillError
from crackfill.segmodel import data as pool
from crackfill.segmodel.network import MEAN, STD, CrackDeepLab, count_parameters

__all__ = ["TrainConfig", "loss_fn", "train", "export_onnx", "predict_logits"]

POS_WEIGHT = 3.0
SELECTION_DATASETS = ("deepcrack", "cfd", "sim")
"""Datasets whose mean validation F1 (2 px) picks the best checkpoint and the threshold
("sim" only when ``sim_val_frames`` puts simulator frames in the validation split)."""
FILL_HOLES_FRACTION = 1e-3
"""Holes of at most this share of the image are filled (the sidecar's fill_holes_fraction):
the floor of a wide simulated groove dips under the threshold in patches (tapered specimen:
91 % of its centreline found without, 100 % with; DeepCrack validation F1 unchanged)."""
THRESHOLDS = tuple(np.round(np.arange(0.25, 0.80, 0.05), 2))


@dataclass
class TrainConfig:
    """Settings of a training run (all stored in ``training.json``)."""

    epochs: int = 40
    batch_size: int = 12
    crop_px: int = 256
    lr: float = 3e-3
    weight_decay: float = 1e-4
    seed: int = 0
    sim_frames: int = 4
    """Simulator frames per shipped specimen added to the training pool (0: none)."""
    sim_repeat: int = 3
    """How many crops of each simulator frame an epoch takes (the frames are large)."""
    edge_centred: float = 0.0
    """Share of crops centred on an edge that is no crack (hard negatives, see Augment)."""
    sim_val_frames: int = 0
    """Simulator frames per specimen added to the validation split (0, default: none; the
    shipped model was chosen on the photographs alone)."""
    val_every: int = 2
    threads: int = 0
    """torch threads; 0: all cores."""


def loss_fn(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Weighted BCE plus soft Dice of ``(N, 1, H, W)`` logits against a 0/1 target."""
    bce = F.binary_cross_entropy_with_logits(
        logits, target, pos_weight=torch.tensor(POS_WEIGHT, dtype=logits.dtype))
    prob = torch.sigmoid(logits)
    inter = (prob * target).sum()
    dice = 1.0 - (2.0 * inter + 1.0) / (prob.sum() + target.sum() + 1.0)
    return bce + dice


def _to_tensor(rgbs: list[np.ndarray]) -> torch.Tensor:
    x = np.stack(rgbs).astype(np.float32) / 255.0
    x = (x - np.asarray(MEAN, np.float32)) / np.asarray(STD, np.float32)
    return torch.from_numpy(np.ascontiguousarray(x.transpose(0, 3, 1, 2)))


@torch.no_grad()
def predict_logits(net: torch.nn.Module, rgb: np.ndarray) -> np.ndarray:
    """Crack logits (H, W) of one whole image (padded by edge replication to a multiple of 32)."""
    h, w = rgb.shape[:2]
    ph, pw = -h % 32, -w % 32
    padded = np.pad(rgb, ((0, ph), (0, pw), (0, 0)), mode="edge") if ph or pw else rgb
    return net(_to_tensor([padded]))[0, 0, :h, :w].numpy()


class _Progress:
    """One line on stderr, rewritten in place: epoch, step, loss, rate, time left."""

    def __init__(self, total_steps: int, stream=sys.stderr):
        self.total, self.stream, self.t0, self.done = total_steps, stream, time.monotonic(), 0
        self.shown = -1.0

    def step(self, epoch: int, epochs: int, loss: float) -> None:
        self.done += 1
        elapsed = time.monotonic() - self.t0
        if elapsed - self.shown < 1.0 and self.done < self.total:
            return
        self.shown = elapsed
        left = elapsed / self.done * (self.total - self.done)
        width = 24
        bar = "#" * int(width * self.done / self.total)
        self.stream.write(f"\repoch {epoch}/{epochs} [{bar:<{width}}] step {self.done}/"
                          f"{self.total} loss {loss:.3f} {elapsed:.0f} s, ~{left:.0f} s left  ")
        self.stream.flush()

    def line(self, text: str) -> None:
        self.stream.write("\r" + text + " " * 20 + "\n")
        self.stream.flush()


def _validate(net, samples: list[pool.Sample], thresholds=(0.5,)) -> dict:
    """Pooled scores per dataset and threshold: ``{threshold: {dataset: summary}}``, with the
    holes the shipped sidecar fills filled."""
    net.eval()
    scores = {t: {} for t in thresholds}
    for s in samples:
        prob = 1.0 / (1.0 + np.exp(-predict_logits(net, s.rgb)))
        largest = int(FILL_HOLES_FRACTION * prob.size)
        for t in thresholds:
            pred = remove_small_holes(prob > t, max_size=largest) if largest else prob > t
            scores[t].setdefault(s.dataset, PooledScores()).add(pred, s.mask)
    net.train()
    return {t: {d: p.summary() for d, p in by.items()} for t, by in scores.items()}


def _selection_f1(by_dataset: dict) -> float:
    found = [by_dataset[d]["f1_tol2"] for d in SELECTION_DATASETS if d in by_dataset]
    return float(np.mean(found)) if found else float(
        np.mean([v["f1_tol2"] for v in by_dataset.values()]))


def export_onnx(net: torch.nn.Module, path: Path, *, threshold: float, notes: str) -> None:
    """Write the network as ONNX (any H, W multiple of 32) and its sidecar JSON, atomically."""
    path = Path(path)
    net = net.eval()
    tmp = path.with_name(path.name + ".part")
    with warnings.catch_warnings():  # the TorchScript exporter needs no onnxscript; it warns
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(net, (torch.zeros(1, 3, 64, 64),), str(tmp), input_names=["image"],
                          output_names=["logits"], opset_version=17, dynamo=False,
                          dynamic_axes={"image": {2: "height", 3: "width"},
                                        "logits": {2: "height", 3: "width"}})
    os.replace(tmp, path)
    sidecar = {"input_size": None, "mean": list(MEAN), "std": list(STD), "output": "logits",
               "threshold": float(threshold), "fill_holes_fraction": FILL_HOLES_FRACTION,
               "notes": notes}
    side = path.with_suffix(".json")
    side.with_name(side.name + ".part").write_text(json.dumps(sidecar, indent=2) + "\n")
    os.replace(side.with_name(side.name + ".part"), side)


def _save(path: Path, state: dict) -> None:
    tmp = path.with_name(path.name + ".part")
    torch.save(state, tmp)
    os.replace(tmp, path)


def train(data: Path, out: Path, config: TrainConfig = TrainConfig(), *, resume: bool = False,
          init: Path | None = None, log=print) -> dict:
    """Train on the pool under ``data`` (plus simulator frames), write ``out``; returns the
    final ``training.json`` dict.

    ``resume``: go on from ``out/last.pt`` (network, optimiser, schedule). ``init``: start
    from the network weights of a checkpoint (``best.pt``/``last.pt`` of another run) with a
    fresh optimiser and schedule: fine-tuning.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(config.seed)
    torch.set_num_threads(config.threads or os.cpu_count() or 1)
    rng = np.random.default_rng(config.seed)

    train_set = pool.load_pool(data, split="train")
    val_set = pool.load_pool(data, split="val")
    if not train_set or not val_set:
        raise CrackfillError(f"{data}: the split left {len(train_set)} training and "
                             f"{len(val_set)} validation images; both must be non-empty")
    log(f"pool: {len(train_set)} training and {len(val_set)} validation images "
        f"({len({(s.dataset, s.photograph) for s in val_set})} validation photographs)")
    if config.sim_frames:
        t = time.monotonic()
        sims = pool.render_specimens(config.sim_frames, seed=config.seed)
        log(f"simulator: {len(sims)} frames rendered in {time.monotonic() - t:.0f} s")
        train_set += sims * config.sim_repeat
    if config.sim_val_frames:
        val_set += pool.render_specimens(config.sim_val_frames, seed=config.seed + 1)
    aug = pool.Augment(config.crop_px, edge_centred=config.edge_centred)

    net = CrackDeepLab()
    opt = torch.optim.AdamW(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    steps_per_epoch = max(1, len(train_set) // config.batch_size)
    total = steps_per_epoch * config.epochs

    def lr_at(step):
        if step < steps_per_epoch:
            return config.lr * (step + 1) / steps_per_epoch
        frac = (step - steps_per_epoch) / max(1, total - steps_per_epoch)
        return config.lr * (0.02 + 0.98 * 0.5 * (1.0 + math.cos(math.pi * frac)))

    start_epoch, history, best = 0, [], {"score": -1.0, "epoch": None}
    last = out / "last.pt"
    if init is not None:
        if resume:
            raise CrackfillError("resume and init exclude each other: resume goes on from "
                                 f"{last}, init starts anew from other weights")
        try:
            net.load_state_dict(torch.load(init, weights_only=False)["net"])
        except (OSError, KeyError, RuntimeError) as exc:
            raise CrackfillError(f"{init}: cannot load network weights from it ({exc}); "
                                 f"give a best.pt or last.pt of train-segmentation") from None
        log(f"starting from the weights of {init}")
    if resume:
        if not last.is_file():
            raise CrackfillError(f"{last}: no checkpoint to resume from; drop --resume")
        state = torch.load(last, weights_only=False)
        net.load_state_dict(state["net"])
        opt.load_state_dict(state["opt"])
        start_epoch, history, best = state["epoch"], state["history"], state["best"]
        rng.bit_generator.state = state["rng"]
        torch.set_rng_state(state["torch_rng"])
        log(f"resumed from {last} after epoch {start_epoch}")
    log(f"network: DeepLabV3+ (MobileNetV2-style backbone), {count_parameters(net):,} "
        f"parameters; {config.epochs} epochs of {steps_per_epoch} steps of "
        f"{config.batch_size} crops of {config.crop_px} px")

    progress = _Progress(total)
    progress.done = start_epoch * steps_per_epoch
    net.train()
    for epoch in range(start_epoch, config.epochs):
        order = rng.permutation(len(train_set))
        losses = []
        for b in range(steps_per_epoch):
            batch = [aug(train_set[i], rng)
                     for i in order[b * config.batch_size:(b + 1) * config.batch_size]]
            x = _to_tensor([rgb for rgb, _ in batch])
            y = torch.from_numpy(np.stack([m for _, m in batch])[:, None].astype(np.float32))
            for group in opt.param_groups:
                group["lr"] = lr_at(epoch * steps_per_epoch + b)
            loss = loss_fn(net(x), y)
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(loss.item())
            progress.step(epoch + 1, config.epochs, float(np.mean(losses[-20:])))
        entry = {"epoch": epoch + 1, "loss": float(np.mean(losses))}
        if (epoch + 1) % config.val_every == 0 or epoch + 1 == config.epochs:
            val = _validate(net, val_set)[0.5]
            entry["val_f1_tol2"] = {d: round(v["f1_tol2"], 4) for d, v in val.items()}
            score = _selection_f1(val)
            if score > best["score"]:
                best = {"score": score, "epoch": epoch + 1}
                _save(out / "best.pt", {"net": net.state_dict(), "epoch": epoch + 1})
        history.append(entry)
        progress.line(f"epoch {epoch + 1}: loss {entry['loss']:.4f}"
                      + (f", validation F1 (2 px) {entry['val_f1_tol2']}"
                         if "val_f1_tol2" in entry else ""))
        _save(last, {"net": net.state_dict(), "opt": opt.state_dict(), "epoch": epoch + 1,
                     "history": history, "best": best, "rng": rng.bit_generator.state,
                     "torch_rng": torch.get_rng_state()})

    net.load_state_dict(torch.load(out / "best.pt", weights_only=False)["net"])
    by_threshold = _validate(net, val_set, THRESHOLDS)
    threshold = max(THRESHOLDS, key=lambda t: _selection_f1(by_threshold[t]))
    metrics = by_threshold[threshold]
    notes = (f"crackfill DeepLabV3+ crack segmenter (crackfill train-segmentation, seed "
             f"{config.seed}, {config.epochs} epochs), best of epoch {best['epoch']}, threshold "
             f"{threshold} chosen on the validation split; trained on DeepCrack, CrackForest "
             f"and masonry photographs plus simulator frames: non-commercial research and "
             f"education only")
    export_onnx(net, out / "crack_seg.onnx", threshold=threshold, notes=notes)
    report = {"config": asdict(config), "parameters": count_parameters(net),
              "best_epoch": best["epoch"], "threshold": float(threshold),
              "validation": metrics, "history": history}
    (out / "training.json").write_text(json.dumps(report, indent=2) + "\n")
    log(f"best epoch {best['epoch']}, threshold {threshold}: validation F1 (2 px) "
        + ", ".join(f"{d} {v['f1_tol2']:.3f}" for d, v in metrics.items()))
    log(f"wrote {out / 'crack_seg.onnx'} and its sidecar, {out / 'training.json'}")
    return report
