"""A contact sheet of synthetic demonstrations: one frame of each (mid-contact, else mid-video) in a grid,
with the ground truth's hand (red) and object (green) boxes and the demonstration's conditions written on it.

For looking at a distribution at a glance (``docs/synth-wide.jpg``); pixels [u, v], boxes ``[x0, y0, x1, y1]``.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


def _tile(path: Path, size: tuple[int, int]) -> np.ndarray:
    from studio.io import open_bundle

    b = open_bundle(path)
    try:
        gt = b.ground_truth()
        w = gt["contact_windows"]
        k = (w[0][0] + w[0][1]) // 2 if w else len(b) // 2
        img = cv2.cvtColor(b.color(k), cv2.COLOR_RGB2BGR)
    finally:
        b.close()
    sx, sy = size[0] / img.shape[1], size[1] / img.shape[0]
    img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
    for key, col in (("hand_box", (40, 40, 230)), ("object_box", (40, 200, 40))):
        box = gt[key][k]
        if box:
            cv2.rectangle(img, (int(box[0] * sx), int(box[1] * sy)), (int(box[2] * sx), int(box[3] * sy)), col, 1)
    names = (gt.get("conditions") or {}).get("names", [])
    lines = [f"{gt['task']} {gt['seed']}: {gt.get('interaction', 'grasp')}"]
    line = ""
    for n in [n for n in names if n not in ("grasp", "push", "pass")]:
        if len(line) + len(n) > 44:
            lines.append(line)
            line = ""
        line += ("" if not line else ", ") + n
    lines.append(line)
    lines = [t for t in lines[:4] if t]
    band = img[:4 + 13 * len(lines)]
    band[:] = (0.45 * band).astype(np.uint8)          # a dark band under the text
    for i, text in enumerate(lines):
        cv2.putText(img, text, (4, 13 + 13 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def contact_sheet(paths: list[Path], out: str | Path, cols: int = 4, tile: tuple[int, int] = (320, 240),
                  quality: int = 80) -> Path:
    """Write the grid of ``paths`` (bundle folders with ``ground_truth.json``) to the JPEG ``out``."""
    tiles = [_tile(Path(p), tile) for p in paths]
    while len(tiles) % cols:
        tiles.append(np.zeros_like(tiles[0]))
    grid = np.vstack([np.hstack(tiles[i:i + cols]) for i in range(0, len(tiles), cols)])
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), grid, [cv2.IMWRITE_JPEG_QUALITY, quality])
    return out
