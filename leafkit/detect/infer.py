"""Inference: a :class:`Detector` loads a checkpoint and finds leaves in an image.

>>> det = Detector.load("reports/detection/model.pt")          # doctest: +SKIP
>>> boxes, scores = det.predict(rgb_image)                       # doctest: +SKIP

``predict`` takes an ``(H, W, 3)`` uint8 **RGB** image (convert OpenCV's BGR with
``cv2.cvtColor(img, cv2.COLOR_BGR2RGB)``) and returns ``boxes`` ``(N, 4)`` xyxy in
that image's pixels and ``scores`` ``(N,)`` (objectness x class probability), highest first.

A detector trained with ``input="rgbh"`` or ``"rgbhv"`` (``Detector.input``) also reads the
frame's depth, as the cues of :mod:`leafkit.detect.cue` (horizontality; and facing with rgbhv):

>>> det.predict(rgb_image, depth=depth_mm, rig=rig)             # doctest: +SKIP

Checkpoints are ``torch.save`` dicts of plain data (state_dict, Darknet sections,
anchors, training config) and are read with ``torch.load(weights_only=True)``, so
loading a file never runs code from it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from leafkit.detect.boxes import batched_nms, cxcywh_to_xyxy
from leafkit.detect.data import INPUT_OF as _INPUT_OF
from leafkit.detect.data import input_size, input_wh
from leafkit.detect.model import YOLO, decode
from leafkit.errors import DataNotFound, FileFormatError, InvalidParameter, LeafkitError, number

_CHANNELS_TEXT = "3 (RGB), 4 (RGB and the horizontality cue) or 5 (RGB, horizontality and facing)"

CHECKPOINT_FORMAT = "leafkit-yolo"
CHECKPOINT_VERSION = 1


def default_device() -> torch.device:
    """The first CUDA GPU when torch sees one, else the CPU."""
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def resolve_device(name: str | torch.device | None = None) -> torch.device:
    """``None`` or ``"auto"`` -> :func:`default_device`; otherwise the named device, checked.

    InvalidParameter for a name torch does not know, DeviceError for a CUDA (or Apple MPS)
    device this machine (or this torch build) does not have.
    """
    from leafkit.errors import DeviceError

    if name is None or (isinstance(name, str) and name == "auto"):
        return default_device()
    try:
        dev = torch.device(name)
    except (RuntimeError, TypeError, ValueError):
        raise InvalidParameter(f"device must be 'auto', 'cpu', 'cuda' or 'cuda:N', got {name!r}") from None
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise DeviceError(f"device {name!r}: no CUDA GPU is available to this torch build ({torch.__version__})")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise DeviceError(f"device {name!r}: this machine has {torch.cuda.device_count()} CUDA device(s)")
    elif dev.type == "mps":
        if not torch.backends.mps.is_available():
            raise DeviceError(f"device {name!r}: no Apple MPS device is available to this torch build ({torch.__version__})")
        if dev.index not in (None, 0):
            raise DeviceError(f"device {name!r}: a Mac has one MPS device, 'mps' (or 'mps:0')")
    elif dev.type != "cpu":
        raise InvalidParameter(f"device must be 'auto', 'cpu', 'cuda' or 'cuda:N', got {name!r}")
    return dev


def postprocess(
    decoded: torch.Tensor, conf_threshold: float = 0.25, iou_threshold: float = 0.45, max_det: int = 300
) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
    """(B, N, 5 + nc) decoded predictions -> per image (boxes xyxy (K, 4), scores (K,), classes (K,)).

    score = objectness x class probability; boxes under ``conf_threshold`` are dropped, then
    per-class NMS at ``iou_threshold``; at most ``max_det`` boxes are kept, highest score first.
    """
    out = []
    for pred in decoded:
        if pred.shape[1] > 5:
            cls_p, cls = pred[:, 5:].max(1)
            score = pred[:, 4] * cls_p
        else:
            score, cls = pred[:, 4], torch.zeros(pred.shape[0], dtype=torch.long, device=pred.device)
        m = score > conf_threshold
        boxes, score, cls = cxcywh_to_xyxy(pred[m, :4]), score[m], cls[m]
        if score.numel() > 10 * max_det:  # bound the NMS cost on an untrained network
            top = score.topk(10 * max_det).indices
            boxes, score, cls = boxes[top], score[top], cls[top]
        # NMS on the CPU: its loop reads one flag per box, which on a GPU is a wait per box
        boxes, score, cls = boxes.cpu(), score.cpu(), cls.cpu()
        keep = batched_nms(boxes, score, cls, iou_threshold)[:max_det]
        out.append((boxes[keep], score[keep], cls[keep]))
    return out


def save_checkpoint(path: str | Path, model: YOLO, extra: dict | None = None) -> Path:
    """Write ``model`` (weights, Darknet sections, anchors) plus ``extra`` fields atomically."""
    from leafkit.fsutil import atomic_path

    state = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "sections": [_plain(s) for s in model.sections],
        "anchors": [list(map(float, a)) for a in model.sections[model.yolo_indices[0] + 1]["anchors"]],
    }
    state["img_size"], state["img_height"] = input_wh(model.img_size)  # the input's width (its side when square)
    state.update(extra or {})
    path = Path(path)
    with atomic_path(path) as tmp:
        torch.save(state, tmp)
    return path


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict:
    """Read a checkpoint safely (``weights_only=True``); DataNotFound / FileFormatError on bad input."""
    path = Path(path)
    if path.is_dir():
        raise DataNotFound(f"weights file {path} is a folder; name the checkpoint in it (e.g. {path}/model.pt)")
    if not path.is_file():
        raise DataNotFound(f"weights file {path} does not exist")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises several types for a non-checkpoint file
        darknet = _darknet_kind(path)
        if darknet:
            raise FileFormatError(
                f"weights file {path}: a Darknet {darknet} file, not a leafkit checkpoint; load the pair with "
                "leafkit.detect.darknet.from_darknet(cfg, weights) and save_checkpoint it (docs/detection.md)"
            ) from None
        raise FileFormatError(f"weights file {path}: not a leafkit checkpoint readable with weights_only=True ({type(exc).__name__})") from None
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        found = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise FileFormatError(f"weights file {path}: expected a {CHECKPOINT_FORMAT!r} checkpoint, found {found!r}")
    for key in ("state_dict", "sections"):
        if key not in state:
            raise FileFormatError(f"weights file {path}: checkpoint has no {key!r} entry")
    return state


def _darknet_kind(path: Path) -> str:
    """".weights" or ".cfg" when ``path`` looks like that half of a Darknet model, else ""."""
    if path.suffix.lower() in (".weights", ".cfg"):
        return path.suffix.lower()
    try:
        with open(path, "rb") as fh:
            head = fh.read(4096)
    except OSError:
        return ""
    return ".cfg" if b"[net]" in head or b"[network]" in head else ""


def model_from_checkpoint(state: dict, path: str | Path = "checkpoint") -> YOLO:
    """Rebuild the network of a loaded checkpoint and load its weights."""
    try:
        model = YOLO(state["sections"])
    except LeafkitError as exc:
        raise FileFormatError(f"weights file {path}: its network description is malformed: {exc}") from None
    except (AttributeError, KeyError, TypeError, ValueError, IndexError) as exc:
        raise FileFormatError(f"weights file {path}: its network description is malformed ({type(exc).__name__}: {exc})") from None
    try:
        model.load_state_dict(state["state_dict"])
    except (RuntimeError, TypeError, AttributeError) as exc:
        raise FileFormatError(f"weights file {path}: weights do not match its network description ({str(exc).splitlines()[0]})") from None
    return model


def _plain(obj):
    """Sections as lists/dicts/str/float only (what weights_only loading accepts)."""
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, (np.generic,)):
        return obj.item()
    return obj


def _conf(value) -> float:
    try:
        v = number("conf_threshold", value, 0.0, 1.0)
    except InvalidParameter:
        v = 1.0
    if v >= 1.0:  # scores are below 1: nothing would pass
        raise InvalidParameter(f"conf_threshold must be a number in [0, 1), got {value!r}")
    return v


#: the largest side of a network input (a typing error, or a tampered checkpoint, of 10^6 would
#: ask for terabytes; Darknet's own configurations stop at 1 280)
MAX_INPUT = 4096

#: the smallest side an image may have: below it letterboxing to the input square would
#: shrink the other side to nothing (a 2 x 4000 strip at 320 px is 0.16 px tall)
MIN_SIDE = 8


def _trained_setting(meta, key: str, default: float, low_open: bool) -> float:
    """A number of a checkpoint's training configuration (``leafkit train`` stores it), in [0, 1]
    ((0, 1] with ``low_open``), else ``default``."""
    cfg = meta.get("config") if isinstance(meta, dict) else None
    value = cfg.get(key) if isinstance(cfg, dict) else None
    if value is None:
        return default
    return float(number(f"its configuration's {key}", value, 0.0, 1.0, low_open=low_open))


def operating_point(meta) -> float:
    """The score threshold a checkpoint's detector is meant to be used at: its training
    configuration's ``score_threshold``, else 0.5."""
    return _trained_setting(meta, "score_threshold", 0.5, low_open=False)


def nms_of(meta) -> float:
    """The NMS overlap a checkpoint's detector was trained and evaluated with: its configuration's
    ``nms_iou``, else 0.45 (Darknet's)."""
    return _trained_setting(meta, "nms_iou", 0.45, low_open=True)


def check_image(image: np.ndarray, name: str = "image", min_side: int = MIN_SIDE) -> np.ndarray:
    """The (H, W, 3) uint8 RGB view of ``image`` a :class:`Detector` takes; InvalidParameter naming
    ``name`` otherwise.  A grey (H, W) image is repeated into three channels and an alpha channel dropped.
    """
    image = np.asarray(image)
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise InvalidParameter(f"{name} must be (H, W, 3) RGB, got shape {image.shape}")
    if image.dtype != np.uint8:
        raise InvalidParameter(f"{name} must be uint8 RGB, got dtype {image.dtype}")
    if min(image.shape[:2]) < min_side:
        raise InvalidParameter(
            f"{name} is {image.shape[1]} x {image.shape[0]} pixels; the detector needs at least "
            f"{min_side} pixels on each side"
        )
    return image[..., :3]


class Detector:
    """A trained YOLO network with its pre- and post-processing.

    Parameters
    ----------
    model : the network
    img_size : network input side S (images are letterboxed to S x S), or ``(width, height)`` of a
        rectangular input; default the network's own (its ``[net]`` width and height)
    conf_threshold : minimum score of a returned box
    iou_threshold : NMS overlap threshold
    max_det : most boxes per image
    device : torch device; default the GPU when present
    names : class names
    """

    def __init__(
        self,
        model: YOLO,
        img_size: int | tuple[int, int] | None = None,
        conf_threshold: float = 0.25,
        iou_threshold: float = 0.45,
        max_det: int = 100,
        device: str | torch.device | None = None,
        names: Sequence[str] = ("leaf",),
    ):
        conf_threshold = _conf(conf_threshold)
        iou_threshold = number("iou_threshold", iou_threshold, 0.0, 1.0, low_open=True)
        max_det = number("max_det", max_det, 1, integer=True)
        img_size = input_size(model.img_size if img_size is None else img_size, high=MAX_INPUT)
        if isinstance(names, str) or not all(isinstance(n, str) for n in names):
            raise InvalidParameter(f"names must be a list of class names, got {names!r}")
        self.device = resolve_device(device)
        # Channels-last (NHWC) layout: the letterboxed images already are NHWC, and the CPU
        # convolutions of the thin networks run ~1.5x faster in it.
        self.model = model.to(self.device).to(memory_format=torch.channels_last).eval()
        self.img_size = img_size  # S, or (width, height)
        self.conf_threshold = conf_threshold
        self.iou_threshold = iou_threshold
        self.max_det = max_det
        self.names = list(names)
        self.meta: dict = {}
        if self.model.in_channels not in _INPUT_OF:
            raise InvalidParameter(f"the network takes {self.model.in_channels} input channels; a Detector "
                                   f"takes {_CHANNELS_TEXT}")

    @property
    def input(self) -> str:
        """``"rgb"``, ``"rgbh"`` for a network that also takes the horizontality cue, or ``"rgbhv"``
        for one that takes horizontality and facing (leafkit.detect.cue), from its input channels."""
        return _INPUT_OF[self.model.in_channels]

    @classmethod
    def load(cls, path: str | Path, **kwargs) -> Detector:
        """A Detector from a leafkit checkpoint (``model.pt`` written by training); its NMS overlap is
        the training configuration's ``nms_iou`` unless ``iou_threshold`` is given."""
        state = load_checkpoint(path)
        model = model_from_checkpoint(state, path)
        # the input's width and height: a checkpoint without img_height is square, one without img_size the network's
        net_w, net_h = input_wh(model.img_size)
        raw = {"img_size": state.get("img_size", net_w)}
        raw["img_height"] = state.get("img_height", raw["img_size"] if "img_size" in state else net_h)
        for key, value in raw.items():
            try:
                raw[key] = int(value)
            except (TypeError, ValueError):
                raise FileFormatError(f"weights file {path}: {key} {value!r} is not an integer") from None
        w, h = raw["img_size"], raw["img_height"]
        try:
            if "img_size" not in kwargs:
                kwargs["img_size"] = input_size((w, h), high=MAX_INPUT)
            operating_point(state)
            if kwargs.get("iou_threshold") is None:  # the NMS the model was evaluated with in training
                kwargs["iou_threshold"] = nms_of(state)
        except InvalidParameter as exc:
            raise FileFormatError(f"weights file {path}: {exc}") from None
        kwargs.setdefault("names", state.get("names", ["leaf"]))
        if model.in_channels not in _INPUT_OF:
            raise FileFormatError(f"weights file {path}: its network takes {model.in_channels} input channels; a "
                                  f"Detector takes {_CHANNELS_TEXT}")
        try:
            det = cls(model, **kwargs)
        except TypeError as exc:  # an unknown keyword
            raise InvalidParameter(f"Detector.load: {exc}") from None
        det.meta = {k: v for k, v in state.items() if k not in ("state_dict", "sections", "optimizer")}
        return det

    #: the smallest side an image may have (see :func:`check_image`)
    MIN_SIDE = MIN_SIDE

    def check_image(self, image: np.ndarray, name: str = "image") -> np.ndarray:
        """The (H, W, 3) uint8 RGB view the network takes; InvalidParameter naming ``name`` otherwise.

        A grey (H, W) image is repeated into three channels and an alpha channel dropped.
        """
        return check_image(image, name, self.MIN_SIDE)

    def cue(self, depth, rig=None, up=None, depth_scale: float | None = None) -> np.ndarray | None:
        """The depth cues of a frame for this detector (None for an RGB one):
        :func:`leafkit.detect.cue.surface_cues` of ``depth`` (uint16 mm or float m unless
        ``depth_scale``, metres per unit, says otherwise) with ``rig`` (default the thesis's
        D435i) and the vertical ``up`` (default the camera's -y axis): (H, W) horizontality for
        an ``"rgbh"`` detector, (H, W, 2) horizontality and facing for an ``"rgbhv"`` one."""
        if self.input == "rgb":
            return None
        from leafkit.camera import rig_of
        from leafkit.detect.cue import surface_cues

        return surface_cues(depth, rig_of(rig), up, depth_scale, input=self.input)

    @torch.no_grad()
    def predict_batch(self, images: Sequence[np.ndarray], conf_threshold: float | None = None, cues=None):
        """Detect on several images; returns a list of ``(boxes (N, 4) xyxy, scores (N,))`` numpy pairs.

        ``cues``: for a detector with depth cues, one per image (:meth:`cue`): (H, W) uint8
        horizontality for ``"rgbh"``, (H, W, 2) for ``"rgbhv"``; an RGB detector ignores them.
        """
        from leafkit.detect.data import boxes_from_letterbox, letterbox

        if isinstance(images, np.ndarray) and images.ndim == 3:
            raise InvalidParameter(f"predict_batch takes a list of images, got one image of shape {images.shape} "
                                   "(use predict for one)")
        if not isinstance(images, (list, tuple, np.ndarray)):
            images = list(images)  # a generator
        if len(images) == 0:
            return []
        conf = self.conf_threshold if conf_threshold is None else _conf(conf_threshold)
        self.model.eval()  # batch-norm running statistics, also when called from inside a training loop
        checked = [self.check_image(im) for im in images]
        if self.input != "rgb":
            k = self.model.in_channels - 3
            if cues is not None and not isinstance(cues, (list, tuple, np.ndarray)):
                cues = list(cues)  # a generator
            if cues is None or len(cues) != len(checked):
                raise InvalidParameter(
                    f"this detector takes depth cues as well as colour (it was trained with input {self.input}): give "
                    "predict depth= (and rig=), or predict_batch one cue per image (Detector.cue); got "
                    f"{'no cues' if cues is None else len(cues)} for {len(checked)} image(s)")
            merged = []
            for j, (im, c) in enumerate(zip(checked, cues, strict=True)):
                c = np.asarray(c)
                c = c[..., None] if c.ndim == 2 else c
                if c.shape != im.shape[:2] + (k,) or c.dtype != np.uint8:
                    what = "channel" if k == 1 else f"x {k} channels"
                    why = (" (the rig's colour camera must match the image)" if c.shape[:2] != im.shape[:2] else
                           " (a cue of another kind: Detector.cue gives this detector's)" if c.shape[2] != k else "")
                    raise InvalidParameter(f"cue {j} must be {im.shape[0]} x {im.shape[1]} uint8 {what} like its "
                                           f"image ({self.input}), got {c.dtype} {np.asarray(cues[j]).shape}{why}")
                merged.append(np.concatenate((im, c), axis=2))
            checked = merged
        boxed = [letterbox(im, self.img_size) for im in checked]
        x = torch.from_numpy(np.stack([b[0] for b in boxed])).to(self.device).permute(0, 3, 1, 2).float().div_(255.0)
        decoded = decode(self.model(x), self.model, self.img_size)
        results = []
        for (boxes, scores, _), (_, r, pad), im in zip(postprocess(decoded, conf, self.iou_threshold, self.max_det), boxed, images, strict=True):
            b = boxes_from_letterbox(boxes.cpu().numpy(), r, pad)
            h, w = np.asarray(im).shape[:2]
            b[:, 0::2] = b[:, 0::2].clip(0, w)
            b[:, 1::2] = b[:, 1::2].clip(0, h)
            s = scores.cpu().numpy()
            keep = (b[:, 2] > b[:, 0]) & (b[:, 3] > b[:, 1])  # a box wholly in the letterbox padding clips to nothing
            results.append((b[keep].astype(np.float32), s[keep].astype(np.float32)))
        return results

    def predict(self, image: np.ndarray, conf_threshold: float | None = None, depth=None, rig=None, up=None,
                cue=None, depth_scale: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Detect leaves in one (H, W, 3) uint8 RGB image -> (boxes (N, 4) xyxy pixels, scores (N,)).

        A detector with depth cues (``"rgbh"``, ``"rgbhv"``) also needs the frame's ``depth`` (with its ``rig``, ``depth_scale``
        and, when known, the vertical ``up``; see :meth:`cue`) or the ``cue`` itself; an RGB one ignores them.
        """
        if self.input != "rgb" and cue is None and depth is not None:
            cue = self.cue(depth, rig, up, depth_scale)
        return self.predict_batch([image], conf_threshold, None if cue is None else [cue])[0]


def evaluate_dataset(detector: Detector, dataset, batch_size: int = 8, score_threshold: float = 0.5, progress: bool = False):
    """AP@0.5 of ``detector`` on a :class:`~leafkit.detect.data.YoloDataset` (no augmentation).

    All detections down to score 0.001 enter the AP; precision and recall are at
    ``score_threshold``.  Returns :class:`~leafkit.detect.metrics.DetectionMetrics`.
    """
    from leafkit.detect.metrics import evaluate_detections
    from leafkit.progress import tqdm

    was_training = detector.model.training
    preds, scores, gts = [], [], []
    idx = range(0, len(dataset), batch_size)
    for start in tqdm(idx, desc="evaluate", disable=not progress, leave=False):
        ids = range(start, min(start + batch_size, len(dataset)))
        files = getattr(dataset, "files", None)
        images = [detector.check_image(dataset.image(i), name=str(files[i]) if files is not None else f"image {i}")
                  for i in ids]
        cues = [dataset.cue(i) for i in ids] if detector.input != "rgb" else None
        for (b, s), i in zip(detector.predict_batch(images, conf_threshold=0.001, cues=cues), ids, strict=True):
            preds.append(b)
            scores.append(s)
            gts.append(dataset.gt_boxes(i))
    detector.model.train(was_training)
    return evaluate_detections(preds, scores, gts, 0.5, score_threshold)


def draw_detections(
    image: np.ndarray,
    boxes: np.ndarray,
    scores: np.ndarray | None = None,
    color: tuple[int, int, int] = (255, 40, 40),
    truth: np.ndarray | None = None,
) -> np.ndarray:
    """A copy of the (H, W, 3) RGB ``image`` with ``boxes`` (and their scores) drawn on it.

    ``truth`` boxes, when given, are drawn in white underneath.
    """
    import cv2

    out = np.ascontiguousarray(np.asarray(image, dtype=np.uint8).copy())
    thick = max(1, round(max(out.shape[:2]) / 320))
    for b in np.asarray(truth if truth is not None else np.zeros((0, 4))).reshape(-1, 4):
        cv2.rectangle(out, (int(b[0]), int(b[1])), (int(b[2]), int(b[3])), (255, 255, 255), thick)
    for k, b in enumerate(np.asarray(boxes).reshape(-1, 4)):
        p1, p2 = (int(round(b[0])), int(round(b[1]))), (int(round(b[2])), int(round(b[3])))
        cv2.rectangle(out, p1, p2, color, thick + 1)
        if scores is not None:
            text, font, size = f"leaf {float(scores[k]):.2f}", cv2.FONT_HERSHEY_SIMPLEX, 0.4 * thick
            (tw, th), base = cv2.getTextSize(text, font, size, thick)
            # above the box; inside its top edge where the image ends above it; never past either side
            y = p1[1] - 4 if p1[1] - 4 - th >= 0 else p1[1] + th + 4
            y = min(max(y, th), out.shape[0] - 1 - base)
            x = min(max(p1[0], 0), max(out.shape[1] - tw - 1, 0))
            cv2.putText(out, text, (x, y), font, size, color, thick, cv2.LINE_AA)
    return out
