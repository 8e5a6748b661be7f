"""Box utilities in torch: format conversion, IoU and non-maximum suppression.

Boxes are ``(N, 4)`` tensors.  ``xyxy`` means (x1, y1, x2, y2) in pixels with
x1 <= x2 and y1 <= y2; ``cxcywh`` means (centre x, centre y, width, height).

NMS is written here rather than imported because torchvision (which has
``torchvision.ops.nms``) cannot be installed beside the CPU torch build that
leafkit pins.  The greedy algorithm is the standard one (keep the highest
score, drop every remaining box that overlaps it by more than the threshold,
repeat); the tests compare it with a brute-force loop.
"""

from __future__ import annotations

import math

import torch

from leafkit.errors import InvalidParameter, is_real


def _check_boxes(name: str, boxes, cols: int = 4, ndim: int | None = 2) -> None:
    """Refuse what is not a tensor of boxes, in one line (these run inside the loss too, so the
    checks are shape and type only, no pass over the values)."""
    if not isinstance(boxes, torch.Tensor):
        raise InvalidParameter(f"{name} must be a torch tensor of boxes, got {type(boxes).__name__}")
    if boxes.ndim < 1 or boxes.shape[-1] != cols or (ndim is not None and boxes.ndim != ndim):
        want = f"(N, {cols})" if ndim == 2 else f"(..., {cols})"
        raise InvalidParameter(f"{name} must have shape {want}, got {tuple(boxes.shape)}")
    if not (boxes.is_floating_point() or boxes.dtype in (torch.int32, torch.int64)):
        raise InvalidParameter(f"{name} must hold numbers, got dtype {boxes.dtype}")


def cxcywh_to_xyxy(boxes: torch.Tensor) -> torch.Tensor:
    """(..., 4) centre/size boxes -> (..., 4) corner boxes."""
    _check_boxes("boxes", boxes, ndim=None)
    cx, cy, w, h = boxes.unbind(-1)
    return torch.stack((cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2), dim=-1)


def xyxy_to_cxcywh(boxes: torch.Tensor) -> torch.Tensor:
    """(..., 4) corner boxes -> (..., 4) centre/size boxes."""
    _check_boxes("boxes", boxes, ndim=None)
    x1, y1, x2, y2 = boxes.unbind(-1)
    return torch.stack(((x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1), dim=-1)


def _floating(boxes: torch.Tensor) -> torch.Tensor:
    """Integer boxes as float64 (exact to 2**53): an int32 area of a 50 000 px box wraps negative."""
    return boxes if boxes.is_floating_point() else boxes.double()


def box_area(boxes: torch.Tensor) -> torch.Tensor:
    """(..., 4) xyxy boxes -> (...,) areas (0 for degenerate boxes; float64 for integer boxes)."""
    _check_boxes("boxes", boxes, ndim=None)
    boxes = _floating(boxes)
    return (boxes[..., 2] - boxes[..., 0]).clamp(min=0) * (boxes[..., 3] - boxes[..., 1]).clamp(min=0)


def box_iou(a: torch.Tensor, b: torch.Tensor, eps: float = 1e-9) -> torch.Tensor:
    """Pairwise IoU of xyxy boxes: (N, 4) and (M, 4) -> (N, M)."""
    _check_boxes("a", a)
    _check_boxes("b", b)
    a, b = _floating(a), _floating(b)
    lt = torch.maximum(a[:, None, :2], b[None, :, :2])
    rb = torch.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = (rb - lt).clamp(min=0).prod(-1)
    union = box_area(a)[:, None] + box_area(b)[None, :] - inter
    return inter / (union + eps)


def elementwise_iou(a: torch.Tensor, b: torch.Tensor, giou: bool = False, eps: float = 1e-9) -> torch.Tensor:
    """IoU (or generalised IoU) of matching rows: (..., 4) xyxy and (..., 4) xyxy -> (...,)."""
    _check_boxes("a", a, ndim=None)
    _check_boxes("b", b, ndim=None)
    if a.shape != b.shape:
        raise InvalidParameter(f"a and b must hold matching rows of boxes, got shapes {tuple(a.shape)} and {tuple(b.shape)}")
    a, b = _floating(a), _floating(b)
    lt = torch.maximum(a[..., :2], b[..., :2])
    rb = torch.minimum(a[..., 2:], b[..., 2:])
    inter = (rb - lt).clamp(min=0).prod(-1)
    union = box_area(a) + box_area(b) - inter + eps
    iou = inter / union
    if not giou:
        return iou
    # GIoU (Rezatofighi et al. 2019): subtract the part of the enclosing box not covered by the union.
    enc = (torch.maximum(a[..., 2:], b[..., 2:]) - torch.minimum(a[..., :2], b[..., :2])).clamp(min=0).prod(-1) + eps
    return iou - (enc - union) / enc


def wh_iou(wh1: torch.Tensor, wh2: torch.Tensor, eps: float = 1e-9) -> torch.Tensor:
    """IoU of boxes sharing a centre, from sizes: (N, 2) and (M, 2) -> (N, M).

    This is the overlap YOLOv3 uses to match a ground-truth box to an anchor.
    """
    _check_boxes("wh1", wh1, cols=2)
    _check_boxes("wh2", wh2, cols=2)
    inter = torch.minimum(wh1[:, None, :], wh2[None, :, :]).prod(-1)
    return inter / (wh1.prod(-1)[:, None] + wh2.prod(-1)[None, :] - inter + eps)


def _check_nms_input(boxes, scores, iou_threshold) -> None:
    _check_boxes("boxes", boxes)
    if not isinstance(scores, torch.Tensor) or scores.shape != (boxes.shape[0],):
        got = tuple(scores.shape) if isinstance(scores, torch.Tensor) else type(scores).__name__
        raise InvalidParameter(f"scores must be a tensor of shape ({boxes.shape[0]},) (one per box), got {got}")
    if not is_real(iou_threshold) or not 0 <= iou_threshold <= 1:
        raise InvalidParameter(f"iou_threshold must be a number in [0, 1], got {iou_threshold!r}")
    # Sorting puts NaN scores first and NaN boxes overlap nothing: both would be kept silently.
    if boxes.numel() and not (bool(torch.isfinite(boxes).all()) and bool(torch.isfinite(scores).all())):
        raise InvalidParameter("boxes and scores must be finite (got NaN or infinity)")


def nms(boxes: torch.Tensor, scores: torch.Tensor, iou_threshold: float) -> torch.Tensor:
    """Greedy non-maximum suppression.

    Parameters
    ----------
    boxes : (N, 4) xyxy tensor
    scores : (N,) tensor
    iou_threshold : a box is suppressed when its IoU with a kept, higher-scoring box is > this

    Returns
    -------
    (K,) int64 tensor of kept indices, in decreasing score order (ties keep the lower index first).
    """
    _check_nms_input(boxes, scores, iou_threshold)
    if boxes.numel() == 0:
        return torch.zeros(0, dtype=torch.long, device=boxes.device)
    # Stable sort so equal scores are visited in index order, like the reference loop in the tests.
    order = torch.sort(scores, descending=True, stable=True).indices
    iou = box_iou(boxes[order], boxes[order])
    n = order.numel()
    suppressed = torch.zeros(n, dtype=torch.bool, device=boxes.device)
    keep = []
    # The IoU matrix is computed once; the loop only walks rows, so it is O(N^2) memory but few
    # Python steps (one per kept box).  Detector outputs are filtered by score first, so N is small.
    for i in range(n):
        if suppressed[i]:
            continue
        keep.append(i)
        suppressed |= iou[i] > iou_threshold
    return order[torch.tensor(keep, dtype=torch.long, device=boxes.device)]


def batched_nms(boxes: torch.Tensor, scores: torch.Tensor, classes: torch.Tensor, iou_threshold: float) -> torch.Tensor:
    """NMS done independently per class (boxes of different classes never suppress each other)."""
    _check_nms_input(boxes, scores, iou_threshold)
    if not isinstance(classes, torch.Tensor) or classes.shape != scores.shape:
        got = tuple(classes.shape) if isinstance(classes, torch.Tensor) else type(classes).__name__
        raise InvalidParameter(f"classes must be a tensor of shape {tuple(scores.shape)} (one per box), got {got}")
    if boxes.numel() == 0:
        return torch.zeros(0, dtype=torch.long, device=boxes.device)
    # Offset each class into its own region of the plane, the usual trick.
    offset = classes.to(boxes.dtype)[:, None] * (boxes.max() - boxes.min() + 1)
    return nms(boxes + offset, scores, iou_threshold)


def clip_boxes(boxes: torch.Tensor, width: float, height: float) -> torch.Tensor:
    """Clip xyxy boxes to the image rectangle [0, width] x [0, height]."""
    _check_boxes("boxes", boxes, ndim=None)
    for name, v in (("width", width), ("height", height)):
        if not is_real(v) or not math.isfinite(v) or v <= 0:
            raise InvalidParameter(f"{name} must be a positive number of pixels, got {v!r}")
    out = boxes.clone()
    out[..., 0::2] = out[..., 0::2].clamp(0, width)
    out[..., 1::2] = out[..., 1::2].clamp(0, height)
    return out
