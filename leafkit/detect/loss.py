"""The YOLOv3 loss (Redmon & Farhadi 2018, as implemented in Darknet's ``yolo_layer.c``).

For every ground-truth box:

* the anchor (over all heads) whose shape overlaps it best (IoU of boxes sharing a
  centre) is made responsible for it, in the grid cell that holds its centre;
  ``multi_anchor_iou`` optionally also makes every other anchor with a shape IoU above
  that value responsible (Darknet's later ``iou_thresh``; it speeds up training of
  small models and is off in the ``thesis`` configuration);
* ``neighbour_cells`` (YOLOv5's assignment, Jocher et al. 2020) also makes the two
  neighbouring cells nearest the centre (one across the nearer vertical cell edge, one
  across the nearer horizontal one) responsible with the same anchors: three times the
  positive examples per box, which shortens training.  Those cells must be able to
  reach the centre, so it needs heads with ``scale_x_y`` 2 (centre offsets in
  (-0.5, 1.5); :func:`leafkit.detect.model.cell_offset`) and the GIoU box loss;
* the responsible prediction gets a box loss, an objectness target of 1 and a class loss.

Every other prediction gets an objectness target of 0, *except* predictions
whose decoded box already overlaps some ground truth by more than
``ignore_thresh``: they are ignored (neither pushed to 0 nor to 1).

Box loss ``"mse"`` is the paper's: the error of (sigmoid(tx), sigmoid(ty), tw, th) against
the cell offset and ``log(w / anchor_w)``, scaled by ``2 - w h`` (relative size) so small
boxes weigh more, with Darknet's gradients: ``scale * (offset - target)`` for the centre and
``scale * (tw - target)`` for the size, with respect to the raw outputs ("our gradient is
t-hat - t", the paper says).  Darknet gets this by passing the error back without the
logistic's derivative; here the centre term is a binary cross-entropy on the logit (whose
gradient is exactly that; with ``scale_x_y`` s, s times the cross-entropy against
``(t + (s - 1) / 2) / s``) and the size term half the squared error.  (A plain squared
error on the sigmoid would give the centre ``sigmoid'`` times that gradient, vanishing as
the sigmoid saturates, and the size twice it.)  ``"giou"`` replaces it by ``1 - GIoU`` of the decoded box
(Rezatofighi et al. 2019), which is invariant to box scale and trains faster.
Objectness and class terms are binary cross-entropy.  Terms are summed over
predictions and divided by the batch size, as Darknet does.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch.nn import functional as F

from leafkit.detect.boxes import box_iou, cxcywh_to_xyxy, elementwise_iou, wh_iou
from leafkit.detect.data import input_wh
from leafkit.detect.model import cell_offset
from leafkit.errors import InvalidParameter

#: The version of the ``"mse"`` box loss: 2 since it has Darknet's gradients (a cross-entropy on the
#: centre's logit, half the squared error on the size); 1 was a squared error on the sigmoid.
#: Checkpoints record it, and resuming a run of another version is said.
MSE_BOX_LOSS_VERSION = 2


@dataclass
class LossConfig:
    """Weights and thresholds of the YOLOv3 loss."""

    box: str = "mse"  # "mse" (the paper) or "giou"
    lambda_box: float = 1.0
    lambda_obj: float = 1.0
    lambda_noobj: float = 1.0
    lambda_cls: float = 1.0
    ignore_thresh: float = 0.7  # Darknet's yolov3.cfg value (the paper's text says 0.5)
    multi_anchor_iou: float | None = None
    obj_iou_target: bool = False  # objectness target = IoU of the responsible prediction (else 1)
    neighbour_cells: bool = False  # also the two nearest neighbouring cells (needs scale_x_y 2 and GIoU)


def yolo_loss(
    heads: list[torch.Tensor],
    targets: torch.Tensor,
    anchors: list[torch.Tensor],
    img_size,
    config: LossConfig | None = None,
    scales_xy: list[float] | None = None,
) -> tuple[torch.Tensor, dict[str, float]]:
    """YOLOv3 loss of one batch.

    Parameters
    ----------
    heads : raw outputs of :class:`~leafkit.detect.model.YOLO`, each (B, A, H, W, 5 + nc)
    targets : (N, 6) rows ``[image index in batch, class, cx, cy, w, h]``, box in [0, 1] of the input
    anchors : per head, (A, 2) anchor sizes in input pixels (``model.anchors``)
    img_size : network input size S (pixels), or ``(width, height)`` of a rectangular input
    scales_xy : per head, the model's ``scale_x_y`` (``model.scales_xy``; default 1 for every head)

    Returns
    -------
    scalar loss (differentiable) and a dict of its parts ``box``, ``obj``, ``cls``, ``total``
    (floats, per image).
    """
    cfg = config or LossConfig()
    scales_xy = [1.0] * len(heads) if scales_xy is None else [float(v) for v in scales_xy]
    if cfg.neighbour_cells and (cfg.box != "giou" or min(scales_xy) < 2.0):
        raise InvalidParameter("neighbour_cells needs the giou box loss and heads with scale_x_y >= 2 (a cell "
                               "then reaches a centre half a cell beyond its edge)")
    device = heads[0].device
    batch = heads[0].shape[0]
    targets = targets.to(device)
    n = targets.shape[0]
    in_w, in_h = input_wh(img_size)
    in_wh = torch.tensor([float(in_w), float(in_h)], device=device)
    gxy = targets[:, 2:4] * in_wh
    gwh = targets[:, 4:6] * in_wh
    gt_xyxy = cxcywh_to_xyxy(torch.cat((gxy, gwh), 1))
    img_idx = targets[:, 0].long()
    cls_idx = targets[:, 1].long()

    all_anchors = torch.cat([a.to(device) for a in anchors], 0)
    head_of = torch.cat([torch.full((a.shape[0],), h, device=device) for h, a in enumerate(anchors)])
    first = torch.cumsum(torch.tensor([0] + [a.shape[0] for a in anchors[:-1]], device=device), 0)
    if n:
        shape_iou = wh_iou(gwh, all_anchors)  # (N, K)
        responsible = F.one_hot(shape_iou.argmax(1), all_anchors.shape[0]).bool()
        if cfg.multi_anchor_iou is not None:
            responsible |= shape_iou > cfg.multi_anchor_iou
    else:
        responsible = torch.zeros(0, all_anchors.shape[0], dtype=torch.bool, device=device)

    box_l = torch.zeros((), device=device)
    obj_l = torch.zeros((), device=device)
    cls_l = torch.zeros((), device=device)
    for h, raw in enumerate(heads):
        b, a, hh, ww, _ = raw.shape
        stride = in_w / ww
        anc = anchors[h].to(device)
        gy, gx = torch.meshgrid(torch.arange(hh, device=device), torch.arange(ww, device=device), indexing="ij")
        grid = torch.stack((gx, gy), -1).view(1, 1, hh, ww, 2).to(raw.dtype)
        pxy = (cell_offset(raw[..., :2], scales_xy[h]) + grid) * stride
        pwh = raw[..., 2:4].clamp(max=8.0).exp() * anc.view(1, a, 1, 1, 2)
        pbox = cxcywh_to_xyxy(torch.cat((pxy, pwh), -1))  # (B, A, H, W, 4)

        obj_target = torch.zeros(b, a, hh, ww, device=device)
        weight = torch.full((b, a, hh, ww), cfg.lambda_noobj, device=device)
        with torch.no_grad():
            for i in range(b):
                g = gt_xyxy[img_idx == i]
                if len(g):
                    best = box_iou(pbox[i].reshape(-1, 4), g).max(1).values.view(a, hh, ww)
                    weight[i][best > cfg.ignore_thresh] = 0.0

        # Ground truth boxes assigned to this head's anchors.
        tj, k = torch.nonzero(responsible & (head_of == h)[None, :], as_tuple=True)
        if tj.numel():
            ai = k - first[h]
            gi = (gxy[tj, 0] / stride).long().clamp(0, ww - 1)
            gj = (gxy[tj, 1] / stride).long().clamp(0, hh - 1)
            if cfg.neighbour_cells:
                fx = gxy[tj, 0] / stride - gi
                fy = gxy[tj, 1] / stride - gj
                di = torch.where(fx < 0.5, -1, 1)
                dj = torch.where(fy < 0.5, -1, 1)
                ni, nj = gi + di, gj + dj
                okx = (ni >= 0) & (ni < ww)
                oky = (nj >= 0) & (nj < hh)
                tj = torch.cat((tj, tj[okx], tj[oky]))
                ai = torch.cat((ai, ai[okx], ai[oky]))
                gi, gj = torch.cat((gi, ni[okx], gi[oky])), torch.cat((gj, gj[okx], nj[oky]))
            bi = img_idx[tj]
            p = raw[bi, ai, gj, gi]  # (M, 5 + nc)
            pb = pbox[bi, ai, gj, gi]
            if cfg.box == "giou":
                box_l = box_l + (1.0 - elementwise_iou(pb, gt_xyxy[tj], giou=True)).sum()
            else:
                txy = gxy[tj] / stride - torch.stack((gi, gj), 1).to(raw.dtype)  # (neighbour cells: giou only)
                twh = torch.log(gwh[tj] / anc[ai] + 1e-9)
                scale = 2.0 - (gwh[tj, 0] * gwh[tj, 1]) / float(in_w * in_h)
                sxy = float(scales_xy[h])
                # d/dt of s * BCE(t, (txy + (s - 1) / 2) / s) = cell_offset(t) - txy: Darknet's centre gradient
                xy = sxy * F.binary_cross_entropy_with_logits(p[:, :2], (txy + 0.5 * (sxy - 1.0)) / sxy,
                                                              reduction="none").sum(1)
                err = xy + 0.5 * (p[:, 2:4] - twh).pow(2).sum(1)
                box_l = box_l + (scale * err).sum()
            if p.shape[1] > 5:
                cls_t = F.one_hot(cls_idx[tj], p.shape[1] - 5).to(raw.dtype)
                cls_l = cls_l + F.binary_cross_entropy_with_logits(p[:, 5:], cls_t, reduction="sum")
            if cfg.obj_iou_target:
                obj_target[bi, ai, gj, gi] = elementwise_iou(pb.detach(), gt_xyxy[tj]).clamp(0.0, 1.0)
            else:
                obj_target[bi, ai, gj, gi] = 1.0
            weight[bi, ai, gj, gi] = cfg.lambda_obj
        obj_l = obj_l + (F.binary_cross_entropy_with_logits(raw[..., 4], obj_target, reduction="none") * weight).sum()

    total = (cfg.lambda_box * box_l + obj_l + cfg.lambda_cls * cls_l) / batch
    parts = {
        "box": float(box_l.detach()) / batch,
        "obj": float(obj_l.detach()) / batch,
        "cls": float(cls_l.detach()) / batch,
        "total": float(total.detach()),
    }
    return total, parts
