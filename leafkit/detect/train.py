"""Training: a config dataclass, named configurations, and the loop.

Named configurations (:data:`CONFIGS`):

``thesis``
    Table 3.1 as written: YOLOv3 (Darknet-53), image size 736, batch 16, 200 epochs,
    SGD lr 0.001, momentum 0.9, weight decay 0.0005, step schedule (size 10 epochs,
    factor 0.1), brightness 0.18, translate 0.12, scale 0.16, flip 0.5.  Needs a GPU.
    Read literally, that schedule multiplies the learning rate by 0.1 every 10 epochs:
    1e-3 for epochs 0-9, 1e-4 for 10-19, ... 1e-22 for 190-199 (1e-23 after the last
    step).  After ~30-40 epochs the rate (1e-6..1e-7) no longer moves float32 weights
    measurably, so the remaining ~160 epochs change almost nothing.
``thesis-multistep``
    The same, but the learning rate drops by 0.1 at 80 % and 90 % of training
    (epochs 160 and 180), the schedule of Darknet's own yolov3.cfg
    (``steps=400000,450000`` of ``max_batches=500200``), with one warm-up epoch.
    Use it when you want the 200 epochs to count.
``quick``
    What runs on a 2-core laptop CPU in under 15 minutes on 600 synthetic images:
    YOLOv3 (the Darknet-53 layout, three scales) at width 0.25 and depth 0.5 (12 of its 23
    residual blocks), image size 320, input ``rgbhv`` (the colour image, the horizontality
    of the surface from the depth image and how squarely the camera sees it,
    :mod:`leafkit.detect.cue`: the class is a nearly horizontal leaf seen face-on, which
    colour alone hardly tells apart from a steeper one or one seen edge-on), 35 epochs of
    batch 8, AdamW with a cosine schedule, an exponential moving average of the weights,
    GIoU box loss weighted x5, objectness target = IoU of the predicted box, the Table 3.1
    augmentations, and bfloat16 autocast where the CPU runs it natively (``amp="auto"``;
    AVX512-BF16 or AMX; without it the same epochs take ~1.45x as long).
``smoke``
    Seconds: a tiny network on a handful of images, to check that everything runs.

Determinism: the seed fixes the weights' initialisation, the anchor k-means, the
shuffling and the augmentation (one numpy Generator per epoch, seeded by
``(seed, epoch)``, so a resumed run draws the same batches as an uninterrupted one).
"""

from __future__ import annotations

import contextlib
import csv
import math
import os
import time
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Callable

import numpy as np

from leafkit.errors import FileFormatError, InvalidParameter, choice, number


def max_threads() -> int:
    """The most CPU threads training uses: 4x the CPUs (at least 8)."""
    return max(4 * (os.cpu_count() or 1), 8)


@dataclass
class TrainConfig:
    """Every setting of a training run (see the module docstring for the named sets)."""

    name: str = "custom"
    # model
    arch: str = "yolov3"  # "yolov3", "yolov3-spp", "yolov3-tiny" or "yolov3-tiny-3l"
    width: float = 1.0
    depth: float = 1.0
    img_size: int | tuple[int, int] = 736  # the square input's side, or (width, height): (384, 288) for 4:3 images
    input: str = "rgb"  # "rgb" (the thesis), "rgbh" (colour and horizontality) or "rgbhv" (and facing; leafkit.detect.cue)
    fit_anchors: bool = True
    # schedule
    epochs: int = 200
    batch_size: int = 16
    optimizer: str = "sgd"  # "sgd", "adam" or "adamw"
    lr: float = 0.001
    momentum: float = 0.9
    weight_decay: float = 0.0005
    lr_schedule: str = "step"  # "step", "multistep", "cosine" or "constant"
    step_size: int = 10
    gamma: float = 0.1
    milestones: tuple[int, ...] = ()
    warmup_epochs: float = 0.0
    min_lr_ratio: float = 0.01  # cosine floor, as a fraction of lr
    ema_decay: float | None = None  # exponential moving average of the weights (None: off)
    ema_ramp: float = 200.0  # EMA warm-up: decay x (1 - exp(-updates / ramp))
    # augmentation (Table 3.1)
    brightness: float = 0.18
    translate: float = 0.12
    scale: float = 0.16
    flip: float = 0.5
    # loss
    box_loss: str = "mse"
    ignore_thresh: float = 0.7
    multi_anchor_iou: float | None = None
    obj_iou_target: bool = False
    scale_xy: float = 1.0  # Darknet's [yolo] scale_x_y: the centre offset's reach (leafkit.detect.model.cell_offset)
    neighbour_cells: bool = False  # YOLOv5's assignment: also the two nearest neighbouring cells (leafkit.detect.loss)
    lambda_box: float = 1.0
    lambda_noobj: float = 1.0
    # evaluation
    eval_every: int = 1
    score_threshold: float = 0.5
    nms_iou: float = 0.45
    # run
    amp: str = "off"  # "off", "bf16" or "auto": bfloat16 autocast of the forward pass where the hardware runs it fast
    seed: int = 0
    threads: int | None = None
    device: str = "auto"
    max_train_images: int | None = None
    max_test_images: int | None = None

    def __post_init__(self):
        from leafkit.detect.data import input_size

        # below 64 px the smallest head's map is 1x1 (batch norm fails); above 2048 px one image is ~50 MB
        self.img_size = input_size(self.img_size, 64, 2048)
        for name in ("epochs", "batch_size"):
            if int(getattr(self, name)) < 1:
                raise InvalidParameter(f"{name} must be >= 1, got {getattr(self, name)!r}")
        if self.optimizer not in ("sgd", "adam", "adamw"):
            raise InvalidParameter(f"optimizer must be sgd, adam or adamw, got {self.optimizer!r}")
        if self.lr_schedule not in ("step", "multistep", "cosine", "constant"):
            raise InvalidParameter(f"lr_schedule must be step, multistep, cosine or constant, got {self.lr_schedule!r}")
        if self.ema_decay is not None and not 0.0 < float(self.ema_decay) < 1.0:
            raise InvalidParameter(f"ema_decay must be in (0, 1) or None, got {self.ema_decay!r}")
        number("threads (None: torch's default)", self.threads, 1, integer=True, none=True)
        number("seed", self.seed, 0, integer=True)
        # the numbers a --set may give: a value outside these is a typing error (lr=-1, momentum=2) or
        # trains nonsense without a word (gamma=-1 flips the rate's sign, ignore_thresh=5 ignores nothing)
        number("lr", self.lr, 0.0, 1.0, low_open=True)
        number("momentum (and Adam's beta1)", self.momentum, 0.0, 0.999)
        number("weight_decay", self.weight_decay, 0.0, 1.0)
        number("gamma (the step schedule's factor)", self.gamma, 0.0, 1.0, low_open=True)
        number("step_size (epochs)", self.step_size, 1, integer=True)
        number("warmup_epochs", self.warmup_epochs, 0.0)
        number("min_lr_ratio", self.min_lr_ratio, 0.0, 1.0)
        number("ema_ramp", self.ema_ramp, 0.0, low_open=True)
        number("width (multiplier)", self.width, 0.0, 4.0, low_open=True)
        number("depth (multiplier)", self.depth, 0.0, 1.0, low_open=True)
        for name in ("brightness", "translate", "scale"):
            number(name, getattr(self, name), 0.0, 0.99)
        number("flip (probability)", self.flip, 0.0, 1.0)
        number("ignore_thresh", self.ignore_thresh, 0.0, 1.0)
        number("multi_anchor_iou", self.multi_anchor_iou, 0.0, 1.0, low_open=True, none=True)
        number("lambda_box", self.lambda_box, 0.0)
        number("lambda_noobj", self.lambda_noobj, 0.0)
        number("eval_every (epochs; 0: at the end only)", self.eval_every, 0, integer=True)
        number("score_threshold", self.score_threshold, 0.0, 1.0)
        number("nms_iou", self.nms_iou, 0.0, 1.0, low_open=True)
        number("max_train_images", self.max_train_images, 1, integer=True, none=True)
        number("max_test_images", self.max_test_images, 1, integer=True, none=True)
        from leafkit.detect.data import INPUTS

        if self.input not in INPUTS:
            raise InvalidParameter(f"input must be rgb, rgbh (colour and horizontality) or rgbhv (colour, horizontality "
                                   f"and facing), got {self.input!r}")
        if self.amp not in ("off", "bf16", "auto"):
            raise InvalidParameter(f"amp must be off, bf16 or auto, got {self.amp!r}")
        if self.box_loss not in ("mse", "giou"):
            raise InvalidParameter(f"box_loss must be mse or giou, got {self.box_loss!r}")
        number("scale_xy (Darknet's scale_x_y)", self.scale_xy, 1.0, 4.0)
        if self.neighbour_cells and (self.box_loss != "giou" or self.scale_xy < 2.0):
            raise InvalidParameter("neighbour_cells needs box_loss giou and scale_xy >= 2: a neighbouring cell must "
                                   f"reach the box's centre (got box_loss {self.box_loss}, scale_xy {self.scale_xy})")
        self.milestones = tuple(int(m) for m in self.milestones)
        if self.lr_schedule == "multistep" and self.epochs > 1 and not any(0 < m < self.epochs for m in self.milestones):
            raise InvalidParameter(
                f"multistep milestones {list(self.milestones)} lie outside epochs 1..{self.epochs - 1}: "
                "the learning rate would never drop (give milestones inside the run)"
            )

    def lr_at(self, epoch: float) -> float:
        """Learning rate at (fractional) ``epoch``, warm-up included."""
        e = float(epoch)
        if self.lr_schedule == "step":
            f = self.gamma ** math.floor(e / self.step_size)
        elif self.lr_schedule == "multistep":
            f = self.gamma ** sum(e >= m for m in self.milestones)
        elif self.lr_schedule == "cosine":
            f = self.min_lr_ratio + (1 - self.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * min(e / self.epochs, 1.0)))
        else:
            f = 1.0
        if self.warmup_epochs > 0 and e < self.warmup_epochs:
            f *= (e + 1e-3) / self.warmup_epochs
        return self.lr * f

    def to_dict(self) -> dict:
        d = asdict(self)
        d["milestones"] = list(self.milestones)
        if isinstance(self.img_size, tuple):
            d["img_size"] = list(self.img_size)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise InvalidParameter(f"unknown training settings: {', '.join(sorted(unknown))}")
        if d.get("lr_schedule") == "multistep":
            # a saved run is read as it was run: checkpoints written before milestones had to lie
            # inside the run (e.g. 20 epochs with drops at 160 and 180) still load
            cfg = cls(**{**d, "lr_schedule": "constant"})
            cfg.lr_schedule = "multistep"
            return cfg
        return cls(**d)


def thesis_config() -> TrainConfig:
    """Table 3.1, literally."""
    return TrainConfig(name="thesis")


#: Darknet's yolov3.cfg lowers the rate at 80 % and 90 % of its batches (steps=400000,450000 of 500200).
MULTISTEP_FRACTIONS = (0.8, 0.9)


def _multistep_milestones(epochs: int) -> tuple[int, ...]:
    return tuple(max(1, min(epochs - 1, round(f * epochs))) for f in MULTISTEP_FRACTIONS)


def thesis_multistep_config(epochs: int = 200) -> TrainConfig:
    """Table 3.1 with Darknet's yolov3.cfg step schedule (drops at 80 % and 90 % of the epochs)."""
    return TrainConfig(
        name="thesis-multistep", epochs=epochs, lr_schedule="multistep",
        milestones=_multistep_milestones(epochs), warmup_epochs=1.0,
    )


def _size_text(size) -> str:
    """``320px`` or ``384x288px``."""
    return f"{size}px" if isinstance(size, int) else f"{size[0]}x{size[1]}px"


def quick_config() -> TrainConfig:
    """Trains on a 2-core CPU in under 15 minutes on 600 synthetic images."""
    return TrainConfig(
        name="quick",
        # a deep, narrow network: at 20 epochs YOLOv3 x0.25 beat YOLOv3-tiny x0.5, x0.75 and at 416 px
        # (docs/detection.md); half its residual blocks cost 0.004 AP and 4 ms a frame less
        arch="yolov3",
        width=0.25,
        depth=0.5,
        img_size=320,
        input="rgbhv",  # colour, horizontality and facing: AP@0.5 0.55 against 0.38 (rgbh, tiny), 0.19 (rgb), all before neighbour cells
        epochs=35,  # ~21 s an epoch with bfloat16 autocast on the 2-core Xeon
        batch_size=8,
        optimizer="adamw",
        lr=0.002,
        weight_decay=0.0005,
        lr_schedule="cosine",
        warmup_epochs=1.0,
        ema_decay=0.998,
        box_loss="giou",
        lambda_box=5.0,
        multi_anchor_iou=0.3,
        obj_iou_target=True,
        # YOLOv5's assignment (three cells learn each box) with the centre offsets it needs:
        # +0.02 test AP at 20 and at 35 epochs on the same frames, at the same cost (docs/detection.md)
        scale_xy=2.0,
        neighbour_cells=True,
        eval_every=5,
        score_threshold=0.25,  # scores are IoU estimates here, not probabilities: 0.5 would be strict
        threads=2,
        amp="auto",  # bfloat16 where the CPU has it: 1.45x faster epochs (docs/detection.md)
    )


def smoke_config() -> TrainConfig:
    """Seconds: a tiny network, tiny images, one epoch."""
    return TrainConfig(
        name="smoke",
        arch="yolov3-tiny",
        width=0.25,
        img_size=96,
        epochs=1,
        batch_size=4,
        optimizer="adamw",
        lr=0.002,
        lr_schedule="constant",
        box_loss="giou",
        multi_anchor_iou=0.3,
        threads=2,
    )


CONFIGS: dict[str, Callable[[], TrainConfig]] = {
    "thesis": thesis_config,
    "thesis-multistep": thesis_multistep_config,
    "quick": quick_config,
    "smoke": smoke_config,
}


def get_config(name: str, **overrides) -> TrainConfig:
    """A named configuration with some fields replaced."""
    choice("training config", name, CONFIGS)
    if name == "thesis-multistep" and "epochs" in overrides and "milestones" not in overrides:
        # the drops stay at 80 % and 90 % of however many epochs are asked for
        return replace(thesis_multistep_config(int(overrides["epochs"])), **overrides)
    cfg = CONFIGS[name]()
    return replace(cfg, **overrides) if overrides else cfg


CURVE_FIELDS = ["epoch", "lr", "train_loss", "box_loss", "obj_loss", "cls_loss", "test_ap50", "test_precision", "test_recall",
                "test_loss", "seconds"]


@dataclass
class TrainResult:
    """What :func:`train` leaves behind."""

    model_path: Path
    curves_path: Path
    metrics: dict
    seconds: float


def _data_fingerprint(train_set) -> str:
    """What identifies a training split for resuming: its images' names and its label files' sizes
    (a moved folder keeps it; another data set, or relabelled boxes, do not)."""
    import hashlib

    h = hashlib.sha1()
    for img, lab in zip(train_set.files, train_set.label_files, strict=True):
        size = lab.stat().st_size if lab.exists() else -1
        h.update(f"{img.relative_to(train_set.images_dir).as_posix()}\t{size}\n".encode())
    return h.hexdigest()[:16]


def _make_optimizer(model, cfg: TrainConfig):
    import torch

    # Weight decay on convolution weights only, not on batch-norm parameters or biases.
    decay, no_decay = [], []
    for name, p in model.named_parameters():
        (decay if name.endswith("conv.weight") else no_decay).append(p)
    groups = [{"params": decay, "weight_decay": cfg.weight_decay}, {"params": no_decay, "weight_decay": 0.0}]
    if cfg.optimizer == "sgd":
        return torch.optim.SGD(groups, lr=cfg.lr, momentum=cfg.momentum, nesterov=False)
    if cfg.optimizer == "adam":
        return torch.optim.Adam(groups, lr=cfg.lr, betas=(cfg.momentum, 0.999))
    return torch.optim.AdamW(groups, lr=cfg.lr, betas=(cfg.momentum, 0.999))


class WeightEMA:
    """Exponential moving average of a model's weights (and batch-norm statistics).

    After every optimiser step ``ema = d * ema + (1 - d) * weights`` with
    ``d = decay * (1 - exp(-updates / ramp))``, so early, still random weights fade quickly.
    Evaluating the average instead of the last weights smooths out the noise of the last
    updates, which matters most in short runs.
    """

    def __init__(self, model, decay: float, ramp: float = 200.0, updates: int = 0):
        import copy

        self.model = copy.deepcopy(model).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.decay, self.ramp, self.updates = float(decay), float(ramp), int(updates)

    def update(self, model) -> None:
        import torch

        self.updates += 1
        d = self.decay * (1.0 - math.exp(-self.updates / self.ramp))
        with torch.no_grad():
            current = model.state_dict()
            for k, v in self.model.state_dict().items():
                if v.dtype.is_floating_point:
                    v.mul_(d).add_(current[k].detach(), alpha=1.0 - d)
                else:
                    v.copy_(current[k])


def amp_enabled(amp: str, device) -> bool:
    """Whether ``amp`` ("off", "bf16", "auto") turns on bfloat16 autocast on ``device``.

    "auto" does where bfloat16 is native: CUDA devices that support it, and CPUs
    with AVX512-BF16 or AMX (oneDNN's bfloat16 kernels; elsewhere PyTorch emulates
    bfloat16 and training would be slower).  Convolutions and matrix products then
    run in bfloat16, batch norm and the loss in float32; on the 2-core Xeon this
    project is measured on, a training step of the quick model takes 0.6-0.8 times
    as long (docs/detection.md).
    """
    import torch

    if amp == "off":
        return False
    if amp == "bf16":
        return True
    if device.type == "cuda":
        # native bfloat16 from compute capability 8 (Ampere) on; torch.cuda.is_bf16_supported() also says
        # yes for the emulated bfloat16 of older GPUs (T4, V100), slower there than float32, and asks GPU 0
        return torch.cuda.get_device_capability(device)[0] >= 8
    if device.type == "cpu":
        try:
            return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
        except (AttributeError, RuntimeError):  # private probe; absent in some builds
            return False
    return False


#: cuBLAS's workspace setting for deterministic matrix products (NVIDIA's documented value); set
#: before the first CUDA call of the process when training on a GPU, unless the user set it
CUBLAS_WORKSPACE = ":4096:8"


@contextlib.contextmanager
def cuda_determinism(device):
    """On a CUDA device, deterministic kernels for the block (restored afterwards); elsewhere nothing.

    cuDNN picks its convolution algorithms by timing them (``benchmark``) and some of its backward
    passes, and the scatter of the loss's targets (``t[b, a, j, i] = ...`` with repeated cells),
    accumulate in whatever order the GPU runs them: an interrupted and resumed run would then not
    repeat an unbroken one.  ``warn_only``: an operation without a deterministic CUDA kernel warns
    instead of stopping the run.  TF32 convolutions stay on (torch's default): GPU results differ
    from CPU results in the last bits either way, but repeat on the same GPU.
    """
    import torch

    if torch.device(device).type != "cuda":  # a torch.device or its name
        yield
        return
    cudnn = torch.backends.cudnn
    saved = (cudnn.deterministic, cudnn.benchmark, torch.are_deterministic_algorithms_enabled(),
             torch.is_deterministic_algorithms_warn_only_enabled())
    cudnn.deterministic, cudnn.benchmark = True, False
    torch.use_deterministic_algorithms(True, warn_only=True)
    try:
        yield
    finally:
        cudnn.deterministic, cudnn.benchmark = saved[0], saved[1]
        torch.use_deterministic_algorithms(saved[2], warn_only=saved[3])


#: what the allocators say in the RuntimeErrors that are not torch.OutOfMemoryError: the CPU's
#: ("DefaultCPUAllocator: can't allocate memory"), cuDNN's and cuBLAS's (CUDNN_STATUS_ALLOC_FAILED,
#: CUBLAS_STATUS_ALLOC_FAILED), Apple MPS's ("MPS backend out of memory")
_OUT_OF_MEMORY_WORDS = ("can't allocate memory", "ALLOC_FAILED", "out of memory")


def _is_out_of_memory(exc: BaseException) -> bool:
    import torch

    return isinstance(exc, torch.OutOfMemoryError) or (isinstance(exc, RuntimeError) and any(w in str(exc) for w in _OUT_OF_MEMORY_WORDS))


@contextlib.contextmanager
def memory_hint(cfg: TrainConfig, device, amp: bool, resumed: bool = False):
    """Out of memory in the block -> one DeviceError line that says what to change (``device``: a
    torch.device or its name; ``resumed``: a resumed run, which keeps its settings, so the hint says
    to start over)."""
    import torch

    from leafkit.detect.data import input_wh
    from leafkit.errors import DeviceError

    device = torch.device(device)
    try:
        yield
    except Exception as exc:
        if not _is_out_of_memory(exc):
            raise
        tips = [f"--batch-size {cfg.batch_size // 2}"] if cfg.batch_size > 1 else []
        if not amp:
            tips.append("--amp bf16 (on a GPU with native bfloat16)" if device.type == "cuda" else "--amp bf16")
        if max(input_wh(cfg.img_size)) > 320:
            tips.append("a smaller --img-size")
        again = " in a new run (--force: a resumed run keeps its settings)" if resumed and cfg.batch_size > 1 else ""
        raise DeviceError(
            f"{device}: out of memory training {cfg.name} ({cfg.arch} width {cfg.width}, batch {cfg.batch_size} at "
            f"{_size_text(cfg.img_size)}); try " + " or ".join(tips or ["a smaller network"]) + again
            + " (docs/detection.md, On a GPU)") from None


def cpu_warning(cfg: TrainConfig, device) -> str | None:
    """What to say when a configuration meant for a GPU is about to train on the CPU (else None)."""
    import torch

    if torch.device(device).type != "cpu" or not cfg.name.startswith("thesis"):
        return None
    return (f"the {cfg.name} configuration is meant for a GPU ({cfg.arch} at {_size_text(cfg.img_size)}, "
            f"{cfg.epochs} epochs): on this machine's CPU it takes weeks; `quick` trains in minutes "
            "(docs/detection.md)")


def _cpu_state(state):
    """An optimizer's state_dict with its tensors (momentum buffers) on the CPU: a last.pt written on a
    GPU then loads anywhere, also with a bare torch.load; load_state_dict moves them back."""
    import torch

    if isinstance(state, dict):
        return {k: _cpu_state(v) for k, v in state.items()}
    if isinstance(state, list | tuple):
        return type(state)(_cpu_state(v) for v in state)
    return state.detach().cpu() if isinstance(state, torch.Tensor) else state


def held_out_loss(model, test_set, cfg: TrainConfig, loss_cfg, device, amp: bool = False) -> float:
    """The training loss of ``model`` on the test split (no augmentation, batch norm in eval mode),
    per image as ``train_loss``: the held-out curve of the over-fitting picture (thesis figure 3.3),
    which falls with the training loss until the network starts to memorise, then turns back up."""
    import torch

    was_training = model.training
    model.eval()
    total, n = 0.0, 0
    with torch.no_grad():
        for x, t, _ in test_set.batches(cfg.batch_size):
            total += _forward_loss(model, x, t, cfg, loss_cfg, device, amp)[1]["total"]
            n += 1
    model.train(was_training)
    return total / n if n else float("nan")


def _forward_loss(model, x, t, cfg: TrainConfig, loss_cfg, device, amp: bool):
    """The network on a batch (bfloat16 autocast when ``amp``) and its loss in float32 (bfloat16 keeps
    8 bits of mantissa: too few for IoUs and sums): ``(loss, parts)`` of :func:`yolo_loss`."""
    import torch

    from leafkit.detect.loss import yolo_loss

    x = x.to(device).contiguous(memory_format=torch.channels_last)
    with torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp):
        pred = model(x)
    return yolo_loss([o.float() for o in pred], t, model.anchors, cfg.img_size, loss_cfg, model.scales_xy)


def _train_epoch(bar, epoch: int, n_batches: int, cfg: TrainConfig, optimizer, model, ema, device, use_amp: bool,
                 loss_cfg) -> dict[str, float]:
    """One epoch's optimiser steps over the batches of ``bar``; the sums of the loss parts."""
    import torch

    sums = {"total": 0.0, "box": 0.0, "obj": 0.0, "cls": 0.0}
    for it, (x, t, _) in enumerate(bar):
        lr = cfg.lr_at(epoch + it / n_batches)
        for g in optimizer.param_groups:
            g["lr"] = lr
        if x.dtype == torch.uint8:
            # divided by a tensor on the GPU: CUDA turns a division by a Python number into a
            # multiplication by its reciprocal, one bit off the CPU's x.float() / 255 for half the bytes
            x = x.pin_memory().to(device, non_blocking=True).float()
            x = x.div_(torch.tensor(255.0, device=device))
        loss, parts = _forward_loss(model, x, t, cfg, loss_cfg, device, use_amp)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        optimizer.step()
        if ema is not None:
            ema.update(model)
        for key in sums:
            sums[key] += parts[key]
        bar.set_postfix(loss=f"{parts['total']:.3f}", lr=f"{lr:.2g}")
    return sums


def train(
    data: str | Path,
    config: TrainConfig | str = "quick",
    out_dir: str | Path = "run",
    resume: bool = False,
    progress: bool = True,
    synthetic: bool | None = None,
    log: Callable[[str], None] | None = None,
    start_over: bool = False,
) -> TrainResult:
    """Train a detector on the YOLO-layout dataset ``data`` (its train split; AP on its test split).

    Writes into ``out_dir``: ``model.pt`` (final weights, Detector.load reads it),
    ``last.pt`` (weights + optimizer state after every epoch, for ``resume``; a resumed run may
    have more epochs than the interrupted one, nothing else may change),
    ``curves.csv`` (per epoch: lr, training loss and its parts, test AP@0.5 where evaluated)
    and ``metrics.json`` (final test AP@0.5, precision, recall, n_images).

    ``synthetic`` labels the outputs; by default it is read from ``data.yaml`` (key
    ``synthetic``) and otherwise false.  ``start_over`` removes an earlier run's ``model.pt``,
    ``last.pt``, ``curves.csv`` and ``metrics.json`` from ``out_dir`` once the data has been read
    (not with ``resume``).
    """
    import torch

    from leafkit.detect import data as data_mod
    from leafkit.detect.anchors import kmeans_anchors
    from leafkit.detect.data import INPUT_OF, INPUTS, Augment, YoloDataset, input_wh, is_synthetic, read_data_yaml
    from leafkit.detect.infer import Detector, check_image, evaluate_dataset, load_checkpoint, save_checkpoint
    from leafkit.detect.loss import MSE_BOX_LOSS_VERSION, LossConfig
    from leafkit.detect.model import YOLOV3_ANCHORS, YOLOV3_TINY_ANCHORS, build_model, num_anchors
    from leafkit.fsutil import atomic_write, write_json
    from leafkit.progress import tqdm

    cfg = get_config(config) if isinstance(config, str) else config
    log = log or (lambda msg: None)
    out = Path(out_dir)
    data = Path(data)
    meta = read_data_yaml(data) if data.is_dir() else {}
    if synthetic is None:
        synthetic = is_synthetic(meta, data / "data.yaml")
    if cfg.threads:
        # more threads than 4x the CPUs only wait for each other (and 100000 made OpenBLAS fail to start
        # its threads and crash); a saved run's count from a bigger machine is capped, not refused
        torch.set_num_threads(min(int(cfg.threads), max_threads()))
    from leafkit.detect.infer import resolve_device

    device = resolve_device(cfg.device)
    if device.type == "cuda":
        os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", CUBLAS_WORKSPACE)  # before the first cuBLAS call
    warn = cpu_warning(cfg, device)
    if warn:
        log(warn)

    train_set = YoloDataset(data, "train", cfg.img_size, Augment(cfg.brightness, cfg.translate, cfg.scale, cfg.flip),
                            limit=cfg.max_train_images, input=cfg.input)
    test_set = YoloDataset(data, "test", cfg.img_size, None, cache=False, limit=cfg.max_test_images, input=cfg.input)
    names = train_set.names
    if not any(len(train_set.classes(i)) for i in range(len(train_set))):
        raise FileFormatError(f"dataset {data}: no labelled boxes in the {len(train_set)} training images "
                              f"({train_set.labels_dir} has no 'class cx cy w h' lines): nothing to learn")
    for split_set in (train_set, test_set):
        if split_set.duplicates:
            n, files = sum(split_set.duplicates.values()), list(split_set.duplicates)
            log(f"{split_set.split}: {n} duplicate label line(s) counted once, in {len(files)} file(s) "
                f"(first {files[0]})")
    # every test image is read (and checked) once now: one the detector cannot take (unreadable, or
    # under Detector.MIN_SIDE pixels) would otherwise stop the run at the first evaluation, an epoch in
    for i in range(len(test_set)):
        check_image(test_set.image(i), name=str(test_set.files[i]))
        if cfg.input != "rgb":
            test_set.cue(i)
    # every training image (and its depth cue) too: an unreadable image, or a depth image of another size
    # or unit, stops the run here, before --force removes the old run's files (load() keeps the
    # letterboxed image for the epochs)
    for i in range(len(train_set)):
        train_set.load(i)
    if not any(len(test_set.classes(i)) for i in range(len(test_set))):
        log(f"warning: the {test_set.split} split ({len(test_set)} images in {test_set.images_dir}) has no labelled "
            "box: its AP@0.5 is not defined and is reported as 0 (export its labels too)")
    fingerprint = _data_fingerprint(train_set)
    k = num_anchors(cfg.arch)
    from leafkit.fsutil import make_dir

    make_dir(out, "run folder")  # only once the data has been found and read

    start_epoch = 0
    last_path = out / "last.pt"
    state = None
    if resume and not last_path.exists():
        log(f"no {last_path} to resume from: starting a new run")
    if resume and last_path.exists():
        state = load_checkpoint(last_path)
        saved = state.get("config", {})
        # Resuming may extend a run (more epochs) and may run elsewhere (device, threads, and amp, whose
        # "auto" depends on the machine; checkpoints from before amp existed read as "off"); any other
        # change would mix two experiments.
        run_only = {"epochs": 0, "device": None, "threads": None, "amp": "off"}
        saved_cfg = TrainConfig.from_dict(saved) if saved else cfg
        if saved and cfg.lr_schedule == saved_cfg.lr_schedule == "multistep":
            # a longer thesis-multistep run computes later drops (80 %, 90 % of --epochs); the run being
            # extended keeps the drops it was trained with
            cfg = TrainConfig.from_dict({**cfg.to_dict(), "milestones": list(saved_cfg.milestones)})
        old, new = {**saved_cfg.to_dict(), **run_only}, {**cfg.to_dict(), **run_only}
        if saved and old != new:
            changed = ", ".join(sorted(k for k in new if old.get(k) != new[k]))
            hint = (f"; resume it with --input {old['input']}" if old.get("input") != new["input"]
                    and changed == "input" else "")  # e.g. a colour-only quick run from before the depth cue
            if not hint:  # e.g. a run of a named configuration that has changed since (quick: tiny rgbh -> rgbhv)
                hint = ("; resume it with its own settings: leafkit train --resume without --config, or in Python "
                        f"train(DATA, TrainConfig.from_dict(load_checkpoint({str(last_path)!r})['config']), "
                        f"{str(out)!r}, resume=True)")
            raise InvalidParameter(
                f"cannot resume {last_path}: it was trained with a different configuration "
                f"({saved.get('name')!r}; changed: {changed}){hint}"
            )
        moved = [k for k in ("device", "threads", "amp") if getattr(saved_cfg, k) != getattr(cfg, k)]
        if moved:
            log(f"resuming {last_path} with another " + ", ".join(
                f"{k} ({getattr(saved_cfg, k)!r} -> {getattr(cfg, k)!r})" for k in moved))
        if cfg.box_loss == "mse" and state.get("mse_box_loss_version", 1) != MSE_BOX_LOSS_VERSION:
            log(f"{last_path} was trained with an earlier form of the mse box loss (version "
                f"{state.get('mse_box_loss_version', 1)}; now {MSE_BOX_LOSS_VERSION}, Darknet's gradients): its "
                "epochs from here on train with the new one; --force starts the run over with it throughout")
        if state.get("data_fingerprint") not in (None, fingerprint):
            raise InvalidParameter(f"cannot resume {last_path}: it was trained on other data (its training images "
                                   f"and labels differ from those of {data}); name the data set it was trained on")
        held = int((state["sections"] or [{}])[0].get("channels", 3))
        if held != INPUTS[cfg.input]:  # e.g. a last.pt without its configuration: named, not a size mismatch
            kind = INPUT_OF.get(held)
            raise InvalidParameter(f"cannot resume {last_path}: its network takes {held} input channels (input "
                                   f"{kind or '?'}), this run's input {cfg.input} takes {INPUTS[cfg.input]}"
                                   + (f"; resume it with --input {kind}" if kind else ""))
        anchors = [tuple(a) for a in state["anchors"]]
        start_epoch = int(state["epoch"]) + 1
        if cfg.epochs < start_epoch:
            # the loop would not run and model.pt would claim fewer epochs than its weights have seen
            raise InvalidParameter(
                f"cannot resume {last_path}: it has trained {start_epoch} epochs, more than the {cfg.epochs} "
                f"asked for (--epochs {cfg.epochs}); ask for {start_epoch} or more"
            )
        if saved_cfg.epochs != cfg.epochs:
            log(f"resuming {last_path} (epoch {start_epoch} done) with another number of "
                f"epochs ({saved_cfg.epochs} -> {cfg.epochs})")
        if start_epoch == cfg.epochs:
            log(f"{last_path} has trained all {cfg.epochs} epochs: nothing to train; its model is evaluated again "
                "(--epochs N with a larger N trains on)")
    else:
        wh = train_set.all_box_sizes()
        if cfg.fit_anchors and len(wh) >= k:
            anchors = [tuple(map(float, a)) for a in kmeans_anchors(wh, k, seed=cfg.seed)]
        else:
            default = YOLOV3_ANCHORS if k == 9 else YOLOV3_TINY_ANCHORS
            side = input_wh(cfg.img_size)[0]  # Darknet's anchors are for 416 x 416: scaled by the width
            anchors = [(w * side / 416, h * side / 416) for w, h in default]

    torch.manual_seed(cfg.seed)
    model = build_model(cfg.arch, len(names), anchors, cfg.width, cfg.depth, cfg.img_size,
                        channels=INPUTS[cfg.input], scale_xy=cfg.scale_xy).to(device)
    # NHWC tensors: the CPU convolutions of these thin networks run ~1.5x faster (same results).
    model = model.to(memory_format=torch.channels_last)
    optimizer = _make_optimizer(model, cfg)
    if start_over and not resume:  # the data, the settings and the network are all good: the old run goes
        for name in ("model.pt", "last.pt", "curves.csv", "metrics.json"):
            (out / name).unlink(missing_ok=True)
    rows: list[dict] = []
    if state is not None:
        model.load_state_dict(state["state_dict"])
        optimizer.load_state_dict(state["optimizer"])
        rows = [dict(r) for r in state.get("curves", [])]
        if "torch_rng" in state:  # a last.pt of leafkit's own; a hand-made or older one starts a fresh stream
            torch.set_rng_state(state["torch_rng"])
        else:
            log(f"{last_path} holds no random state: the resumed run's augmentation differs from an unbroken one")
    ema = None
    if cfg.ema_decay is not None:
        ema = WeightEMA(model, cfg.ema_decay, cfg.ema_ramp)
        if state is not None and "ema_state_dict" in state:
            ema.model.load_state_dict(state["ema_state_dict"])
            ema.updates = int(state.get("ema_updates", 0))
    evaluated = ema.model if ema is not None else model
    loss_cfg = LossConfig(
        box=cfg.box_loss, lambda_box=cfg.lambda_box, lambda_noobj=cfg.lambda_noobj,
        ignore_thresh=cfg.ignore_thresh, multi_anchor_iou=cfg.multi_anchor_iou, obj_iou_target=cfg.obj_iou_target,
        neighbour_cells=cfg.neighbour_cells,
    )
    detector = Detector(evaluated, cfg.img_size, conf_threshold=0.001, iou_threshold=cfg.nms_iou, device=device, names=names)
    n_batches = math.ceil(len(train_set) / cfg.batch_size)
    use_amp = amp_enabled(cfg.amp, device)
    extra_base = {"config": cfg.to_dict(), "names": names, "synthetic": synthetic, "data_fingerprint": fingerprint,
                  "mse_box_loss_version": MSE_BOX_LOSS_VERSION}
    t0 = time.perf_counter()
    earlier_seconds = float(state.get("train_seconds", 0.0)) if state is not None else 0.0  # of the runs resumed
    log(f"training {cfg.name}: {cfg.arch} width {cfg.width} at {_size_text(cfg.img_size)} on {len(train_set)} images, "
        f"{cfg.epochs} epochs, device {device}")
    on_gpu = device.type == "cuda"
    final = None  # the last epoch's evaluation, when this session trains it
    with cuda_determinism(device), memory_hint(cfg, device, use_amp, resumed=state is not None):
        for epoch in range(start_epoch, cfg.epochs):
            te = time.perf_counter()
            model.train()
            rng = np.random.default_rng([cfg.seed, epoch])
            # on a GPU: batches prepared a step ahead in a thread, copied as uint8 from pinned memory;
            # the thread stops with the epoch, also when a step raises (the traceback keeps the bar)
            batches = train_set.batches(cfg.batch_size, rng, shuffle=True, as_uint8=on_gpu)
            source = data_mod.Prefetch(batches) if on_gpu else contextlib.nullcontext(batches)
            with source as src:
                bar = tqdm(src, total=n_batches, desc=f"epoch {epoch + 1}/{cfg.epochs}", disable=not progress,
                           leave=False)
                sums = _train_epoch(bar, epoch, n_batches, cfg, optimizer, model, ema, device, use_amp, loss_cfg)
            row = {
                "epoch": epoch + 1,
                "lr": cfg.lr_at(epoch),
                "train_loss": sums["total"] / n_batches,
                "box_loss": sums["box"] / n_batches,
                "obj_loss": sums["obj"] / n_batches,
                "cls_loss": sums["cls"] / n_batches,
                "test_ap50": "",
                "test_precision": "",
                "test_recall": "",
                "test_loss": "",
            }
            last = epoch + 1 == cfg.epochs
            if last or (cfg.eval_every and (epoch + 1) % cfg.eval_every == 0):
                m = evaluate_dataset(detector, test_set, score_threshold=cfg.score_threshold)
                row.update(test_ap50=m.ap50, test_precision=m.precision, test_recall=m.recall,
                           test_loss=held_out_loss(evaluated, test_set, cfg, loss_cfg, device, use_amp))
                log(f"epoch {epoch + 1}: loss {row['train_loss']:.3f}, test AP@0.5 {m.ap50:.3f}")
                if last:
                    final = m
            else:
                log(f"epoch {epoch + 1}: loss {row['train_loss']:.3f}")
            row["seconds"] = time.perf_counter() - te
            rows.append(row)
            with atomic_write(out / "curves.csv") as fh:
                w = csv.DictWriter(fh, fieldnames=CURVE_FIELDS)
                w.writeheader()
                w.writerows(rows)
            resume_state = {**extra_base, "epoch": epoch, "optimizer": _cpu_state(optimizer.state_dict()),
                            "curves": rows, "torch_rng": torch.get_rng_state(),
                            "train_seconds": earlier_seconds + time.perf_counter() - t0}
            if ema is not None:
                resume_state.update(ema_state_dict=_cpu_state(ema.model.state_dict()), ema_updates=ema.updates)
            save_checkpoint(last_path, model, resume_state)
        seconds = earlier_seconds + time.perf_counter() - t0  # every session of the run, resumed ones too
        if final is None:  # nothing left to train (a finished run resumed): its model is evaluated again
            final = evaluate_dataset(detector, test_set, score_threshold=cfg.score_threshold)
    metrics = {
        **final.as_dict(),
        "synthetic": synthetic,
        "config": cfg.name,
        "epochs": cfg.epochs,
        "n_train_images": len(train_set),
        "train_seconds": seconds,
        "device": str(device),
        "data": str(data),
    }
    model_path = save_checkpoint(out / "model.pt", evaluated, {**extra_base, "epoch": cfg.epochs - 1, "metrics": metrics})
    write_json(out / "metrics.json", metrics)
    return TrainResult(model_path, out / "curves.csv", metrics, seconds)
