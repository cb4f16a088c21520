"""`torchscript` segmenter: a user's semantic-segmentation model from a file (issue 18 item 2).

No glue code: export the model with ``torch.jit.script`` / ``torch.jit.trace`` and
``torch.jit.save(m, "model.pt", _extra_files={"class_names.json": json.dumps(names)})`` (or give
the names in the config), then point :class:`TorchScriptSegmenterConfig.model_path` at it.

Model contract (checked at load time on a dummy input, and on every call):

* input: one float32 tensor of shape (1, 3, H, W), RGB, values in [0, 1], then
  ``(x - mean) / std`` per channel with the config's ``mean`` / ``std`` (default 0 / 1, i.e. no
  normalisation; ImageNet models want mean (0.485, 0.456, 0.406), std (0.229, 0.224, 0.225)).
  (H, W) = ``input_size`` (the frame is resized bilinearly) or the frame's own size when empty.
* output: a tensor (1, C, h, w) (or (C, h, w)) of per-class scores, ``output`` = "logits"
  (softmax applied here) or "probabilities"; any (h, w): the label image is resized (nearest) to
  the frame's depth. Alternatively an integer tensor (1, h, w) / (h, w) of class indices
  (confidence 1). A tuple / list / dict output uses its first tensor (dict: key "out" if present,
  as torchvision's segmentation models answer).
* classes: C names (``class_names`` in the config, else the model file's extra file
  ``class_names.json``, a JSON list). Each name is mapped to a project category by the
  LabelMapper (systems/perception/label_vocabulary.py), so "background", "ceiling" or any name
  the table does not know becomes unknown (0); pixels whose class probability is below
  ``min_score`` are unknown too.

Runs on the CPU with ``num_threads`` torch threads (1 by default: the control loop's machine).
torch is imported only when the segmenter is built.
"""

import dataclasses
import json

import numpy as np

from systems.perception.label_vocabulary import LabelMapper, LabelMapperConfig
from systems.perception.segmentation import SegmentationResult
from systems.types import RgbdFrame


class TorchScriptSegmenterError(ValueError):
    """A model that cannot be loaded or breaks the contract (module doc)."""


@dataclasses.dataclass(kw_only=True)
class TorchScriptSegmenterConfig:
    model_path: str = ""  # the TorchScript file (torch.jit.save)
    class_names: list[str] = dataclasses.field(default_factory=list)  # C names; empty = the file's class_names.json
    input_size: list[int] = dataclasses.field(default_factory=list)  # [H, W] the model wants; empty = the frame's size
    mean: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])  # per-channel, subtracted from [0, 1] RGB
    std: list[float] = dataclasses.field(default_factory=lambda: [1.0, 1.0, 1.0])  # per-channel divisor after the mean
    output: str = "logits"  # "logits" (softmax here) | "probabilities" (already normalised per pixel)
    min_score: float = 0.3  # pixels whose class probability is below this are unknown
    num_threads: int = 1  # torch intra-op threads (torch.set_num_threads)
    labels: LabelMapperConfig = dataclasses.field(default_factory=LabelMapperConfig)  # class name -> category


class TorchScriptSegmenter:
    """``segment(frame) -> SegmentationResult`` with a TorchScript model (module doc)."""

    name = "torchscript"

    def __init__(self, config: TorchScriptSegmenterConfig, label_mapper: LabelMapper | None = None):
        try:
            import torch
        except ImportError as e:  # pragma: no cover - torch is a core dependency here
            raise TorchScriptSegmenterError("the torchscript segmenter needs torch") from e
        self.config = cfg = config
        if cfg.output not in ("logits", "probabilities"):
            raise TorchScriptSegmenterError(f"output must be 'logits' or 'probabilities', got {cfg.output!r}")
        if len(cfg.mean) != 3 or len(cfg.std) != 3 or any(float(s) <= 0 for s in cfg.std):
            raise TorchScriptSegmenterError("mean and std must have 3 entries, std > 0")
        if cfg.input_size and (len(cfg.input_size) != 2 or any(int(v) <= 0 for v in cfg.input_size)):
            raise TorchScriptSegmenterError(f"input_size must be [H, W], got {cfg.input_size}")
        self._torch = torch
        torch.set_num_threads(max(1, int(cfg.num_threads)))
        extra = {"class_names.json": ""}
        try:
            self.model = torch.jit.load(str(cfg.model_path), map_location="cpu", _extra_files=extra)
        except (RuntimeError, ValueError, OSError) as e:
            raise TorchScriptSegmenterError(f"cannot load TorchScript model {cfg.model_path!r}: "
                                            f"{str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
        self.model.eval()
        names = list(cfg.class_names)
        if not names and extra["class_names.json"]:
            try:
                names = json.loads(extra["class_names.json"])
            except (ValueError, TypeError):
                names = None
            if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
                raise TorchScriptSegmenterError(f"{cfg.model_path}: class_names.json is not a JSON list of strings")
        if not names:
            raise TorchScriptSegmenterError(f"{cfg.model_path}: no class names (config class_names or the "
                                            "model file's extra file class_names.json)")
        self.class_names = names
        self.label_mapper = label_mapper or LabelMapper(cfg.labels)
        self._lut = np.array([self.label_mapper(n).category_id for n in names], np.int32)
        self._mean = torch.tensor([float(v) for v in cfg.mean], dtype=torch.float32).view(1, 3, 1, 1)
        self._std = torch.tensor([float(v) for v in cfg.std], dtype=torch.float32).view(1, 3, 1, 1)
        h, w = (int(cfg.input_size[0]), int(cfg.input_size[1])) if cfg.input_size else (32, 32)
        self._run(np.zeros((h, w, 3), np.uint8), (h, w))  # the contract, checked once at load time

    def describe(self) -> dict:
        return {"segmenter": "torchscript", "model_path": str(self.config.model_path),
                "classes": len(self.class_names),
                "mapped": {n: self.label_mapper(n).category for n in self.class_names[:64]},
                **self.label_mapper.describe()}

    def _run(self, rgb: np.ndarray, out_shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        torch, cfg = self._torch, self.config
        x = torch.from_numpy(np.ascontiguousarray(rgb, np.uint8)).permute(2, 0, 1)[None].float() / 255.0
        if cfg.input_size:
            x = torch.nn.functional.interpolate(x, size=(int(cfg.input_size[0]), int(cfg.input_size[1])),
                                                mode="bilinear", align_corners=False)
        x = (x - self._mean) / self._std
        with torch.inference_mode():
            y = self.model(x)
        if isinstance(y, dict):
            y = y.get("out", next(iter(y.values()), None))
        if isinstance(y, (tuple, list)):
            y = y[0] if y else None
        if not isinstance(y, torch.Tensor):
            raise TorchScriptSegmenterError(f"model output must be a tensor, got {type(y).__name__}")
        if y.dtype.is_floating_point:
            if y.dim() == 3:
                y = y[None]
            if y.dim() != 4 or y.shape[0] != 1 or y.shape[1] != len(self.class_names):
                raise TorchScriptSegmenterError(f"model output of shape {tuple(y.shape)}: expected "
                                                f"(1, {len(self.class_names)}, h, w) class scores")
            p = torch.softmax(y.float(), dim=1) if cfg.output == "logits" else y.float()
            conf, idx = p[0].max(dim=0)
            conf, idx = conf.numpy(), idx.numpy()
        else:
            if y.dim() == 3:
                y = y[0]
            if y.dim() != 2:
                raise TorchScriptSegmenterError(f"integer model output of shape {tuple(y.shape)}: expected (h, w)")
            idx = y.numpy().astype(np.int64)
            if idx.size and (idx.min() < 0 or idx.max() >= len(self.class_names)):
                raise TorchScriptSegmenterError("integer model output has class indices outside the class names")
            conf = np.ones(idx.shape, np.float32)
        labels = self._lut[idx]
        labels[~np.isfinite(conf) | (conf < cfg.min_score)] = 0
        if labels.shape != tuple(out_shape):
            import cv2

            labels = cv2.resize(labels, (out_shape[1], out_shape[0]), interpolation=cv2.INTER_NEAREST)
            conf = cv2.resize(conf.astype(np.float32), (out_shape[1], out_shape[0]), interpolation=cv2.INTER_NEAREST)
        conf = np.where(labels != 0, np.clip(conf, 0, 1), 0).astype(np.float32)
        return labels.astype(np.int32), conf

    def segment(self, frame: RgbdFrame) -> SegmentationResult:
        rgb = np.asarray(frame.rgb)
        depth = np.asarray(frame.depth)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.size == 0 or depth.ndim != 2 or depth.size == 0:
            raise TorchScriptSegmenterError("frame needs a colour image and a depth image")
        labels, conf = self._run(rgb, depth.shape)
        return SegmentationResult(labels=labels, confidence=conf)
