"""Instances as open-vocabulary segmenters return them, and the label image they make.

An instance is a free-text label, a score and a mask (full-image boolean) or only a box
(x0, y0, x1, y1 in pixels, exclusive ends). Masks travel as COCO run-length encodings
(``{"size": [h, w], "counts": [...]}`` uncompressed, or pycocotools' compressed string) or as a
single-channel PNG (non-zero = inside); :func:`mask_from_json` / :func:`mask_to_json` convert.

:func:`rasterize_instances` paints them into a label image aligned with the frame's depth:
labels mapped to categories by a LabelMapper (an unknown phrase paints nothing), instances below
``min_score`` dropped, higher scores painted last (they win where instances overlap); a mask of
another size is resized (nearest) to the depth image; a box-only instance labels only the
pixels inside the box whose depth lies within ``box_depth_band_m`` of the median depth of the
box's central half (so a box does not label the floor and the wall behind the object).
Pure functions on numpy arrays.
"""

import dataclasses

import numpy as np

from systems.image_codec import RequestError, b64decode, decode_png, encode_png
from systems.perception.segmentation import SegmentationResult

MAX_MASK_SIDE = 8192  # largest mask side accepted from the wire


@dataclasses.dataclass(kw_only=True)
class SegmentInstance:
    label: str  # free text ("armchair", "potted plant")
    score: float  # in [0, 1]
    mask: np.ndarray | None = None  # (h, w) bool in the image's pixels, or None (box only)
    box: tuple[float, float, float, float] | None = None  # x0, y0, x1, y1 pixels (exclusive ends), or None


@dataclasses.dataclass(kw_only=True)
class RasterizeConfig:
    min_score: float = 0.3  # instances scoring below this are dropped
    box_depth_band_m: float = 0.4  # a box-only instance labels pixels within this of its median depth
    box_core_fraction: float = 0.5  # the median depth is taken over this central fraction of the box (per side)


# ------------------------------------------------------------------------------------ RLE


def rle_encode(mask: np.ndarray) -> list[int]:
    """COCO uncompressed counts: column-major runs, starting with a run of zeros."""
    flat = np.asarray(mask, bool).ravel(order="F").astype(np.int8)
    if flat.size == 0:
        return []
    change = np.flatnonzero(np.diff(flat)) + 1
    bounds = np.concatenate([[0], change, [flat.size]])
    runs = np.diff(bounds).tolist()
    return ([0] + runs) if flat[0] == 1 else runs


def rle_decode(counts: list[int], h: int, w: int) -> np.ndarray:
    """Inverse of :func:`rle_encode`; RequestError(422) when the counts do not cover h x w."""
    c = np.asarray(counts, np.int64)
    if c.ndim != 1 or (c.size and c.min() < 0) or int(c.sum()) != h * w:
        raise RequestError(422, f"mask counts must be non-negative and sum to {h} x {w} = {h * w}")
    vals = (np.arange(c.size) % 2).astype(bool)
    return np.repeat(vals, c).reshape((h, w), order="F")


def rle_to_string(counts: list[int]) -> str:
    """pycocotools' compressed RLE string (``rleToString``: LEB128-like, 5 bits a character)."""
    out = []
    for i, x in enumerate(int(v) for v in counts):
        if i > 2:
            x -= int(counts[i - 2])
        more = True
        while more:
            c = x & 0x1F
            x >>= 5
            more = (x != -1) if (c & 0x10) else (x != 0)
            if more:
                c |= 0x20
            out.append(chr(c + 48))
    return "".join(out)


def rle_from_string(s: str, max_runs: int) -> list[int]:
    """Inverse of :func:`rle_to_string` (``rleFrString``); RequestError(422) on garbage."""
    counts: list[int] = []
    p, n = 0, len(s)
    while p < n:
        x, k, more = 0, 0, True
        while more:
            if p >= n or k > 12:
                raise RequestError(422, "mask counts: truncated compressed RLE string")
            c = ord(s[p]) - 48
            if not 0 <= c < 64:
                raise RequestError(422, "mask counts: invalid character in compressed RLE string")
            x |= (c & 0x1F) << (5 * k)
            more = bool(c & 0x20)
            p += 1
            k += 1
            if not more and (c & 0x10):
                x |= -1 << (5 * k)
        if len(counts) > 2:
            x += counts[-2]
        counts.append(x)
        if len(counts) > max_runs:
            raise RequestError(422, f"mask counts: more than {max_runs} runs")
    return counts


def mask_to_json(mask: np.ndarray, fmt: str = "rle") -> dict:
    """``{"size": [h, w], "counts": str}`` (fmt "rle", compressed) or ``{"png": base64}``."""
    m = np.asarray(mask, bool)
    if fmt == "rle":
        return {"size": [int(m.shape[0]), int(m.shape[1])], "counts": rle_to_string(rle_encode(m))}
    if fmt == "png":
        import base64

        return {"png": base64.b64encode(encode_png(m.astype(np.uint8) * 255)).decode("ascii")}
    raise ValueError(f"mask format must be 'rle' or 'png', got {fmt!r}")


def mask_from_json(doc, what: str = "mask") -> np.ndarray:
    """A (h, w) bool mask from either wire form; RequestError(422) for anything malformed."""
    if not isinstance(doc, dict):
        raise RequestError(422, f"{what}: must be an object with 'size' + 'counts' or 'png'")
    if "png" in doc:
        data = doc["png"]
        if not isinstance(data, str):
            raise RequestError(422, f"{what}.png: must be a base64 string")
        if data.startswith("data:image/png;base64,"):
            data = data[len("data:image/png;base64,"):]
        img = decode_png(b64decode(data, f"{what}.png"), None, np.uint8, f"{what}.png")
        if max(img.shape) > MAX_MASK_SIDE:
            raise RequestError(422, f"{what}.png: larger than {MAX_MASK_SIDE} per side")
        return img > 0
    size, counts = doc.get("size"), doc.get("counts")
    if (not isinstance(size, (list, tuple)) or len(size) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= MAX_MASK_SIDE for v in size)):
        raise RequestError(422, f"{what}.size: must be [h, w] with 1 <= h, w <= {MAX_MASK_SIDE}")
    h, w = int(size[0]), int(size[1])
    if isinstance(counts, str):
        counts = rle_from_string(counts, h * w + 1)
    elif isinstance(counts, list) and len(counts) <= h * w + 1 and all(
            isinstance(v, int) and not isinstance(v, bool) for v in counts):
        pass
    else:
        raise RequestError(422, f"{what}.counts: must be a compressed RLE string or a list of at most "
                                f"h * w + 1 integers")
    return rle_decode(counts, h, w)


# ------------------------------------------------------------------------------------ label image


def _resize_nearest(mask: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    if mask.shape == tuple(shape):
        return mask
    import cv2

    return cv2.resize(mask.astype(np.uint8), (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST) > 0


def _box_mask(box, depth: np.ndarray, image_shape: tuple[int, int], cfg: RasterizeConfig) -> np.ndarray:
    h, w = depth.shape
    sy, sx = h / max(image_shape[0], 1), w / max(image_shape[1], 1)
    x0, y0, x1, y1 = (float(v) for v in box)
    ix0, ix1 = int(np.clip(np.floor(x0 * sx), 0, w)), int(np.clip(np.ceil(x1 * sx), 0, w))
    iy0, iy1 = int(np.clip(np.floor(y0 * sy), 0, h)), int(np.clip(np.ceil(y1 * sy), 0, h))
    out = np.zeros((h, w), bool)
    if ix1 <= ix0 or iy1 <= iy0:
        return out
    sub = depth[iy0:iy1, ix0:ix1]
    valid = np.isfinite(sub) & (sub > 0)
    f = float(np.clip(cfg.box_core_fraction, 0.05, 1.0))
    bh, bw = sub.shape
    cy0, cx0 = int(bh * (1 - f) / 2), int(bw * (1 - f) / 2)
    core = sub[cy0:max(cy0 + 1, bh - cy0), cx0:max(cx0 + 1, bw - cx0)]
    core = core[np.isfinite(core) & (core > 0)]
    if core.size == 0:
        return out
    med = float(np.median(core))
    out[iy0:iy1, ix0:ix1] = valid & (np.abs(sub - med) <= cfg.box_depth_band_m)
    return out


def rasterize_instances(instances: list[SegmentInstance], depth: np.ndarray, image_shape: tuple[int, int],
                        label_mapper, config: RasterizeConfig | None = None) -> tuple[SegmentationResult, dict]:
    """(labels + confidence aligned with ``depth``, info {instances, painted, unknown_label,
    low_score, labels: {phrase: category}}). ``image_shape`` (h, w) is the image the segmenter saw
    (its boxes' pixel frame); ``label_mapper(phrase) -> LabelMatch``."""
    cfg = config or RasterizeConfig()
    depth = np.asarray(depth, np.float32)
    shape = depth.shape
    labels = np.zeros(shape, np.int32)
    conf = np.zeros(shape, np.float32)
    info = {"instances": len(instances), "painted": 0, "unknown_label": 0, "low_score": 0, "labels": {}}
    for inst in sorted(instances, key=lambda i: float(i.score)):
        score = float(inst.score)
        if not np.isfinite(score) or score < cfg.min_score:
            info["low_score"] += 1
            continue
        match = label_mapper(inst.label)
        info["labels"][str(inst.label)[:64]] = match.category
        if match.category_id == 0:
            info["unknown_label"] += 1
            continue
        if inst.mask is not None:
            sel = _resize_nearest(np.asarray(inst.mask, bool), shape)
        elif inst.box is not None:
            sel = _box_mask(inst.box, depth, image_shape, cfg)
        else:
            continue
        labels[sel] = match.category_id
        conf[sel] = min(1.0, score)
        info["painted"] += 1
    return SegmentationResult(labels=labels, confidence=conf), info


def labels_to_instances(labels: np.ndarray, confidence: np.ndarray | None = None,
                        names: dict[int, str] | None = None, min_area_px: int = 1) -> list[SegmentInstance]:
    """A label image as instances (one per 8-connected component of each non-zero id), as a
    segmenter would return them: label = ``names[id]``, score = the component's mean confidence,
    mask and box. For the simulated backends behind the service."""
    import cv2

    labels = np.asarray(labels)
    conf = np.ones(labels.shape, np.float32) if confidence is None else np.asarray(confidence, np.float32)
    out = []
    for cid in (int(v) for v in np.unique(labels) if int(v) != 0):
        name = (names or {}).get(cid)
        if name is None:
            continue
        n, comp, stats, _ = cv2.connectedComponentsWithStats((labels == cid).astype(np.uint8), connectivity=8)
        for k in range(1, n):
            if int(stats[k, cv2.CC_STAT_AREA]) < min_area_px:
                continue
            m = comp == k
            x, y = int(stats[k, cv2.CC_STAT_LEFT]), int(stats[k, cv2.CC_STAT_TOP])
            bw, bh = int(stats[k, cv2.CC_STAT_WIDTH]), int(stats[k, cv2.CC_STAT_HEIGHT])
            out.append(SegmentInstance(label=name, score=float(conf[m].mean()), mask=m,
                                       box=(float(x), float(y), float(x + bw), float(y + bh))))
    return out
