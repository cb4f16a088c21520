"""`remote` segmenter: an open-vocabulary segmenter on another machine, over HTTP (issue 18 item 1).

Both ends of the wire live here, with the world-model service's conventions (systems/remote_http.py:
loopback by default, bearer token, size limits, strict schema, bounded concurrency, timeouts):

* :class:`RemoteSegmenter` (the client) implements the ``Segmenter`` protocol
  (systems/perception/segmentation.py): it sends the frame's colour image (and, if configured,
  depth) to ``{base_url}/segment`` under one deadline, reads back *instances* (free-text label,
  score, mask or box) and paints them into a label image aligned with the frame's depth
  (systems/perception/instances.py), the labels mapped to categories by a LabelMapper
  (systems/perception/label_vocabulary.py; unknown phrases paint nothing). Every failure is a
  :class:`SegmenterError` with the reason (the Mapper counts ``segmenter_error``; the hardware
  station's asynchronous stage counts failures and latency).
* :func:`create_app` builds the FastAPI service around any backend with
  ``segment_instances(SegmentRequest) -> list[SegmentInstance]`` (``scripts/serve_segmenter.py``
  is its command line). :class:`SimulatedInstanceBackend` serves this project's simulated
  segmenters (ground truth, noisy) that way: they need the frame's ground-truth labels, which the
  client sends only with ``send_labels`` (a simulation-only channel, like the emulator's labels).

Wire format (JSON both ways, no pickle):

  request   {"image": "data:image/png;base64,..." (or jpeg), "prompts": [str, ...] (the vocabulary
            an open-vocabulary model is asked for; may be empty), "timestamp": float,
            "mask_format": "rle" | "png", "depth": {"encoding": "png16", "shape": [h, w], "data":
            base64, "scale": 0.001} (optional), "labels": {"encoding": "png16", ...} (optional,
            simulation only)}
  response  {"instances": [{"label": str, "score": float in [0, 1], "mask": {"size": [h, w],
            "counts": str | [int]} | {"png": base64} | null, "box": [x0, y0, x1, y1] | null}],
            "image_size": [h, w], "backend": str, "is_simulated": bool, "wall_time_s": float,
            "version": "1.0"}

Masks are COCO RLE (pycocotools' compressed string or the uncompressed list, column-major) or a
single-channel PNG; boxes are pixels of the sent image, exclusive ends. A GPU server wraps its
model (GLEE, Grounded-SAM, ...) in an object with ``segment_instances`` and serves it with
``create_app`` (BUILD_NOTES.md, "Segmenters for the robot"). This module imports neither drake
nor torch; httpx (client) and fastapi + pydantic (service) are the optional ``remote`` extra.
"""

import base64
import dataclasses
import json
import math
import time

import numpy as np

from systems.image_codec import RequestError, b64decode, decode_image, decode_png, depth_to_png16_mm
from systems.image_codec import encode_image_data_url, encode_png
from systems.perception.instances import (RasterizeConfig, SegmentInstance, labels_to_instances, mask_from_json,
                                          mask_to_json, rasterize_instances)
from systems.perception.label_vocabulary import LabelMapper, LabelMapperConfig
from systems.perception.segmentation import SegmentationResult
from systems.remote_http import ClientOwner, RetryingClient, ServiceGuard, ascii_text
from systems.types import RgbdFrame

SERVICE_VERSION = "1.0"
API_NAME = "open-vocabulary instances /segment"


class SegmenterError(ValueError):
    """A failed segmentation: unreachable service, refused request, malformed answer."""


@dataclasses.dataclass(kw_only=True)
class RemoteSegmenterConfig:
    base_url: str = "http://127.0.0.1:8766"  # service root (an SSH tunnel to the GPU server); http(s) only
    token_file: str | None = None  # file holding the bearer token (first line); None = no Authorization header
    timeout_s: float = 2.0  # deadline of one segment() call: all attempts, backoff and transfers (s)
    retries: int = 1  # extra attempts after the first, only after a connection error or an HTTP 5xx
    backoff_s: float = 0.05  # first backoff (s), doubling, never past the deadline
    connect_timeout_s: float = 0.5  # connect timeout of one attempt (s, also capped by the deadline)
    max_request_bytes: int = 16 * 1024 * 1024  # largest request sent (the service's default limit)
    max_response_bytes: int = 16 * 1024 * 1024  # largest response accepted
    max_instances: int = 1024  # more instances in one answer is a SegmenterError
    image_format: str = "png"  # "png" (lossless) | "jpeg" (smaller, lossy)
    send_depth: bool = False  # also send depth (png16 mm) for backends that use it
    send_labels: bool = False  # SIMULATION ONLY: send the frame's ground-truth labels (simulated backends)
    prompts: list[str] = dataclasses.field(default_factory=list)  # vocabulary asked for; empty = every object / structure category name
    mask_format: str = "rle"  # what the service is asked to answer: "rle" | "png"
    rasterize: RasterizeConfig = dataclasses.field(default_factory=RasterizeConfig)  # instances -> label image
    labels: LabelMapperConfig = dataclasses.field(default_factory=LabelMapperConfig)  # free text -> category


@dataclasses.dataclass(kw_only=True)
class SegmenterServiceConfig:
    max_request_bytes: int = 16 * 1024 * 1024  # larger bodies -> 413 (before reading, by Content-Length)
    max_side: int = 4096  # largest image side (pixels) -> 422
    max_prompts: int = 512  # most prompts in one request -> 422
    max_instances: int = 1024  # a backend answering more is truncated to the best-scoring ones
    max_concurrency: int = 1  # backend calls running at once (1 for one GPU)
    max_queue: int = 4  # requests admitted beyond the running ones; more -> 503
    queue_timeout_s: float = 5.0  # longest wait for a backend slot -> 503
    backend_timeout_s: float = 10.0  # longest backend call -> 504 (the slot stays taken until it returns)
    body_timeout_s: float = 10.0  # longest time to receive the body -> 408
    token: str | None = None  # bearer token (None = no authentication; then bind to loopback only)


@dataclasses.dataclass(kw_only=True)
class SegmentRequest:
    """A decoded request, as a backend sees it."""

    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray | None = None  # (H, W) float32 metres, 0 = invalid; None if not sent
    labels: np.ndarray | None = None  # (H, W) int32 ground-truth ids; simulation only; None if not sent
    prompts: list[str] = dataclasses.field(default_factory=list)
    timestamp: float = 0.0
    mask_format: str = "rle"


def default_prompts() -> list[str]:
    """Every object and structure category name, as words ("tv monitor", "trash can")."""
    from scenes import categories

    return [c.name.replace("_", " ") for c in categories.all_categories() if c.kind in ("object", "structure")]


# ==================================================================================== wire


def encode_request(frame: RgbdFrame, cfg: RemoteSegmenterConfig) -> bytes:
    """The JSON body for one frame (colour image, optional depth / labels)."""
    rgb = np.asarray(frame.rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.size == 0:
        raise ValueError(f"frame has no colour image (rgb shape {rgb.shape})")
    doc = {"prompts": list(cfg.prompts) or default_prompts(),
           "timestamp": float(frame.timestamp) if math.isfinite(frame.timestamp) else 0.0,
           "mask_format": cfg.mask_format}
    if cfg.send_depth:
        d = np.asarray(frame.depth, np.float32)
        doc["depth"] = {"encoding": "png16", "shape": list(d.shape), "scale": 0.001,
                        "data": base64.b64encode(encode_png(depth_to_png16_mm(d))).decode("ascii")}
    if cfg.send_labels:
        lab = np.asarray(frame.labels)
        if lab.ndim == 2 and lab.size and lab.min() >= 0 and lab.max() <= 65535:
            doc["labels"] = {"encoding": "png16", "shape": list(lab.shape),
                             "data": base64.b64encode(encode_png(lab.astype(np.uint16))).decode("ascii")}
    image = encode_image_data_url(rgb, cfg.image_format)
    rest = json.dumps(doc, separators=(",", ":"), allow_nan=False).encode("utf-8")
    return b'{"image":"' + image + b'",' + rest[1:]


def _request_models():
    from typing import Annotated, Literal, Optional

    from pydantic import BaseModel, ConfigDict, Field

    class _Strict(BaseModel):
        model_config = ConfigDict(strict=True, extra="forbid")

    class Png16(_Strict):
        encoding: Literal["png16"]
        shape: tuple[Annotated[int, Field(ge=1, le=8192)], Annotated[int, Field(ge=1, le=8192)]]
        data: str
        scale: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=1e3)] = 0.001

    class SegmentJSON(_Strict):
        image: str
        prompts: list[Annotated[str, Field(max_length=128)]] = []
        timestamp: Annotated[float, Field(allow_inf_nan=False)] = 0.0
        mask_format: Literal["rle", "png"] = "rle"
        depth: Optional[Png16] = None
        labels: Optional[Png16] = None

    return SegmentJSON


def decode_request(body: bytes, cfg: SegmenterServiceConfig, needs_labels: bool = False,
                   needs_depth: bool = False) -> SegmentRequest:
    """Validates a body; RequestError 400 (not a JSON object) / 422 (schema, images, limits)."""
    from pydantic import ValidationError

    model = _request_models()
    try:
        req = model.model_validate_json(body)
    except ValidationError as e:
        errs = e.errors()
        first = "; ".join(f"{'.'.join(str(x) for x in er.get('loc', ())) or 'body'}: {er.get('msg', 'invalid')}"
                          for er in errs[:3])
        if errs and errs[0].get("type") in ("json_invalid", "model_type"):
            raise RequestError(400, "body is not a JSON object: " + first) from None
        raise RequestError(422, first) from None
    if len(req.prompts) > cfg.max_prompts:
        raise RequestError(422, f"prompts: {len(req.prompts)} exceed the limit {cfg.max_prompts}")
    rgb = decode_image(req.image, int(cfg.max_side), "image")
    shape = rgb.shape[:2]

    def png16(a, name):
        if tuple(a.shape) != shape:
            raise RequestError(422, f"{name}.shape {list(a.shape)} differs from the image's {list(shape)}")
        return decode_png(b64decode(a.data, f"{name}.data"), shape, np.uint16, f"{name}: png16 data")

    depth = labels = None
    if req.depth is not None:
        depth = png16(req.depth, "depth").astype(np.float32) * np.float32(req.depth.scale)
    if req.labels is not None:
        labels = png16(req.labels, "labels").astype(np.int32)
    if needs_labels and labels is None:
        raise RequestError(422, "this backend is a simulated segmenter: it needs 'labels' (the ground truth)")
    if needs_depth and depth is None:
        raise RequestError(422, "this backend needs 'depth'")
    return SegmentRequest(rgb=rgb, depth=depth, labels=labels, prompts=list(req.prompts),
                          timestamp=float(req.timestamp), mask_format=req.mask_format)


def instance_to_json(inst: SegmentInstance, mask_format: str) -> dict:
    return {"label": str(inst.label), "score": float(np.clip(inst.score, 0.0, 1.0)),
            "mask": None if inst.mask is None else mask_to_json(inst.mask, mask_format),
            "box": None if inst.box is None else [float(v) for v in inst.box]}


def decode_response(doc, max_instances: int) -> tuple[list[SegmentInstance], dict]:
    """(instances, meta) from a response document; SegmenterError for anything malformed."""
    if not isinstance(doc, dict) or not isinstance(doc.get("instances"), list):
        raise SegmenterError("remote segmenter: response has no 'instances' list")
    items = doc["instances"]
    if len(items) > max_instances:
        raise SegmenterError(f"remote segmenter: {len(items)} instances exceed max_instances={max_instances}")
    out = []
    try:
        for i, it in enumerate(items):
            if not isinstance(it, dict) or not isinstance(it.get("label"), str):
                raise ValueError(f"instances[{i}]: needs a string 'label'")
            score = it.get("score")
            if isinstance(score, bool) or not isinstance(score, (int, float)) or not 0.0 <= float(score) <= 1.0:
                raise ValueError(f"instances[{i}].score must be a number in [0, 1]")
            mask = None if it.get("mask") is None else mask_from_json(it["mask"], f"instances[{i}].mask")
            box = it.get("box")
            if box is not None:
                if (not isinstance(box, list) or len(box) != 4
                        or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                                   for v in box)):
                    raise ValueError(f"instances[{i}].box must be [x0, y0, x1, y1] (finite pixels)")
                box = tuple(float(v) for v in box)
            if mask is None and box is None:
                raise ValueError(f"instances[{i}]: needs a 'mask' or a 'box'")
            out.append(SegmentInstance(label=it["label"][:128], score=float(score), mask=mask, box=box))
    except (ValueError, RequestError) as e:
        raise SegmenterError(f"remote segmenter: malformed response: {e}") from None
    meta = {"backend": ascii_text(doc.get("backend", "unknown")),
            "is_simulated": bool(doc.get("is_simulated", False)),
            "server_wall_time_s": float(doc["wall_time_s"]) if isinstance(doc.get("wall_time_s"), (int, float)) else float("nan")}
    return out, meta


# ==================================================================================== client


class RemoteSegmenter(ClientOwner):
    """The `remote` segmenter: a client of the segmenter service (module doc).

    Thread-safe (one pooled httpx client); ``close()`` or use it as a context manager.
    ``segment_with_info(frame)`` also returns the call's figures (attempts, bytes, instances,
    round trip, label mapping)."""

    name = "remote"

    def __init__(self, config: RemoteSegmenterConfig | None = None, label_mapper: LabelMapper | None = None):
        self.config = cfg = config or RemoteSegmenterConfig()
        if cfg.image_format not in ("png", "jpeg") or cfg.mask_format not in ("rle", "png"):
            raise ValueError("remote segmenter: image_format must be png|jpeg and mask_format rle|png")
        if int(cfg.max_instances) <= 0:
            raise ValueError("remote segmenter: max_instances must be > 0")
        self.label_mapper = label_mapper or LabelMapper(cfg.labels)
        self._http = RetryingClient(cfg, name="remote segmenter", error_cls=SegmenterError)
        self.base_url = self._http.base_url
        self._server = {"backend": "unknown", "is_simulated": False}

    def health(self) -> dict:
        doc = self._http.get_json("/health")
        self._server = {"backend": ascii_text(doc.get("backend", "unknown")),
                        "is_simulated": bool(doc.get("is_simulated", False))}
        return doc

    def describe(self) -> dict:
        return {"segmenter": "remote", "base_url": self.base_url, "server_backend": self._server["backend"],
                "is_simulated": self._server["is_simulated"], "send_labels": bool(self.config.send_labels),
                **self.label_mapper.describe()}

    def segment_with_info(self, frame: RgbdFrame) -> tuple[SegmentationResult, dict]:
        cfg = self.config
        t0 = time.perf_counter()
        deadline = time.monotonic() + float(cfg.timeout_s)
        depth = np.asarray(frame.depth)
        if depth.ndim != 2 or depth.size == 0:
            raise SegmenterError("remote segmenter: frame has no depth image to align labels with")
        try:
            body = encode_request(frame, cfg)
        except (ValueError, TypeError) as e:
            raise SegmenterError(f"remote segmenter: cannot encode the frame: {e}") from None
        if len(body) > int(cfg.max_request_bytes):
            raise SegmenterError(f"remote segmenter: request of {len(body)} bytes exceeds "
                                 f"max_request_bytes={cfg.max_request_bytes}")
        t_send = time.perf_counter()
        _, data, attempts = self._http.call("POST", "/segment", body, deadline)
        t_recv = time.perf_counter()
        try:
            doc = json.loads(data.decode("utf-8"))
        except (ValueError, UnicodeDecodeError) as e:
            raise SegmenterError(f"remote segmenter: the service did not answer JSON: {e}") from None
        instances, meta = decode_response(doc, int(cfg.max_instances))
        self._server = {"backend": meta["backend"], "is_simulated": meta["is_simulated"]}
        image_shape = tuple(np.asarray(frame.rgb).shape[:2])
        result, info = rasterize_instances(instances, depth, image_shape, self.label_mapper, cfg.rasterize)
        info.update(meta, attempts=attempts, request_bytes=len(body), response_bytes=len(data),
                    encode_s=t_send - t0, round_trip_s=t_recv - t_send, wall_time_s=time.perf_counter() - t0)
        return result, info

    def segment(self, frame: RgbdFrame) -> SegmentationResult:
        return self.segment_with_info(frame)[0]


# ==================================================================================== service


class SegmenterInstanceBackend:
    """Serves any ``Segmenter`` (label image) as instances: one per 8-connected component of each
    category, its label the category's name as words ("tv monitor"), its score the component's
    mean confidence. E.g. a TorchScript model on the GPU server."""

    needs_labels = False
    is_simulated = False

    def __init__(self, segmenter, min_area_px: int = 4):
        from scenes import categories

        self.segmenter = segmenter
        self.min_area_px = int(min_area_px)
        self.name = f"{'simulated:' if self.is_simulated else ''}" \
                    f"{segmenter.describe().get('segmenter', type(segmenter).__name__)}"
        self._names = {c.id: c.name.replace("_", " ") for c in categories.all_categories() if c.id != 0}

    def segment_instances(self, req: SegmentRequest) -> list[SegmentInstance]:
        shape = req.rgb.shape[:2]
        depth = req.depth if req.depth is not None else np.ones(shape, np.float32)
        labels = req.labels if req.labels is not None else np.zeros((0, 0), np.int32)
        frame = RgbdFrame(rgb=req.rgb, depth=depth, labels=labels, timestamp=float(req.timestamp),
                          source="remote_request")
        seg = self.segmenter.segment(frame)
        return labels_to_instances(seg.labels, seg.confidence, self._names, self.min_area_px)


class SimulatedInstanceBackend(SegmenterInstanceBackend):
    """A simulated segmenter (GroundTruthSegmenter / NoisySegmenter) behind the service: it reads
    the request's ground-truth labels. SIMULATION ONLY."""

    needs_labels = True
    is_simulated = True


def create_app(backend, config: SegmenterServiceConfig | None = None):
    """The FastAPI app serving ``backend`` (``segment_instances(SegmentRequest) -> list[SegmentInstance]``;
    optional attributes ``name``, ``is_simulated``, ``needs_labels``, ``needs_depth``).

    ``POST /segment``: the request JSON (module doc) -> the instances JSON.
    ``GET /health``: backend name, is_simulated, version, limits, counters."""
    from fastapi import FastAPI, Request
    from fastapi.responses import JSONResponse

    cfg = config or SegmenterServiceConfig()
    backend_name = ascii_text(getattr(backend, "name", type(backend).__name__))
    simulated = bool(getattr(backend, "is_simulated", False))
    needs_labels = bool(getattr(backend, "needs_labels", False))
    needs_depth = bool(getattr(backend, "needs_depth", False))
    st = ServiceGuard(cfg, backend_name, thread_name="segmenter-call")
    app = FastAPI(title="Schrödinger's Navigator segmenter service", version=SERVICE_VERSION,
                  docs_url=None, redoc_url=None, openapi_url=None)

    def run_backend(req: SegmentRequest) -> dict:
        t0 = time.perf_counter()
        instances = backend.segment_instances(req)
        if not isinstance(instances, (list, tuple)) or not all(isinstance(i, SegmentInstance) for i in instances):
            raise SegmenterError("segment_instances must return a list of SegmentInstance")
        instances = sorted(instances, key=lambda i: -float(i.score))[:int(cfg.max_instances)]
        h, w = req.rgb.shape[:2]
        for i in instances:
            if i.mask is not None and np.asarray(i.mask).shape != (h, w):
                raise SegmenterError(f"backend mask of shape {np.asarray(i.mask).shape} is not the image's {(h, w)}")
        return {"instances": [instance_to_json(i, req.mask_format) for i in instances],
                "image_size": [int(h), int(w)], "backend": backend_name, "is_simulated": simulated,
                "wall_time_s": time.perf_counter() - t0, "version": SERVICE_VERSION}

    st.add_health(app, api=API_NAME, version=SERVICE_VERSION, is_simulated=simulated, needs_labels=needs_labels,
                  needs_depth=needs_depth, max_side=cfg.max_side)

    @app.post("/segment")
    async def segment(request: Request):
        return await st.handle(request, lambda body: decode_request(body, cfg, needs_labels, needs_depth),
                               run_backend, JSONResponse)

    app.state.segmenter_state = st
    return app
