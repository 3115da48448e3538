"""Small geometric helpers shared by several stages (boxes in pixels)."""

from studio.geometry.boxes import box_iou, clip_box

__all__ = ["box_iou", "clip_box"]
