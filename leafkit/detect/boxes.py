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

import torch


def cxcywh_to_xyxy(boxes: torch.Tensor) -> torch.Tensor:
    """(..., 4) centre/size boxes -> (..., 4) corner boxes."""
    cx, cy, w, h = boxes.unbind(-1)
    return torch.stack((cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2), dim=-1)


def xyxy_to_cxcywh(boxes: torch.Tensor) -> torch.Tensor:
    """(..., 4) corner boxes -> (..., 4) centre/size boxes."""
    x1, y1, x2, y2 = boxes.unbind(-1)
    return torch.stack(((x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1), dim=-1)


def box_area(boxes: torch.Tensor) -> torch.Tensor:
    """(..., 4) xyxy boxes -> (...,) areas (0 for degenerate boxes)."""
    return (boxes[..., 2] - boxes[..., 0]).clamp(min=0) * (boxes[..., 3] - boxes[..., 1]).clamp(min=0)


def box_iou(a: torch.Tensor, b: torch.Tensor, eps: float = 1e-9) -> torch.Tensor:
    """Pairwise IoU of xyxy boxes: (N, 4) and (M, 4) -> (N, M)."""
    lt = torch.maximum(a[:, None, :2], b[None, :, :2])
    rb = torch.minimum(a[:, None, 2:], b[None, :, 2:])
    inter = (rb - lt).clamp(min=0).prod(-1)
    union = box_area(a)[:, None] + box_area(b)[None, :] - inter
    return inter / (union + eps)


def elementwise_iou(a: torch.Tensor, b: torch.Tensor, giou: bool = False, eps: float = 1e-9) -> torch.Tensor:
    """IoU (or generalised IoU) of matching rows: (..., 4) xyxy and (..., 4) xyxy -> (...,)."""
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
    inter = torch.minimum(wh1[:, None, :], wh2[None, :, :]).prod(-1)
    return inter / (wh1.prod(-1)[:, None] + wh2.prod(-1)[None, :] - inter + eps)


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
    if boxes.numel() == 0:
        return torch.zeros(0, dtype=torch.long, device=boxes.device)
    # Offset each class into its own region of the plane, the usual trick.
    offset = classes.to(boxes.dtype)[:, None] * (boxes.max() - boxes.min() + 1)
    return nms(boxes + offset, scores, iou_threshold)


def clip_boxes(boxes: torch.Tensor, width: float, height: float) -> torch.Tensor:
    """Clip xyxy boxes to the image rectangle [0, width] x [0, height]."""
    out = boxes.clone()
    out[..., 0::2] = out[..., 0::2].clamp(0, width)
    out[..., 1::2] = out[..., 1::2].clamp(0, height)
    return out
