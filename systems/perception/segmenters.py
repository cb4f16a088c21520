"""Which segmenter a station runs, as one typed config (issue 18 item 4).

``SegmenterSpec.kind``:

* ``"none"``: no segmentation stage; frames keep the camera's labels (a real camera has none:
  0x0, so the Mapper counts ``label_shape_mismatch`` and maps geometry only; the DDS emulator
  attaches its renderer's ground truth);
* ``"ground_truth"`` / ``"noisy"``: the simulated segmenters on the frame's own labels
  (simulation and emulator only);
* ``"remote"``: :class:`~systems.perception.remote_segmenter.RemoteSegmenter` (a service);
* ``"torchscript"``: :class:`~systems.perception.torchscript_segmenter.TorchScriptSegmenter`.

Any kind but "none" runs behind :class:`~systems.perception.async_segmentation.AsyncSegmentation`
with ``stage`` (off the control loop; latency and failures counted).
"""

import dataclasses

from systems.perception.async_segmentation import AsyncSegmentationConfig
from systems.perception.remote_segmenter import RemoteSegmenterConfig
from systems.perception.segmentation import NoisySegmenterConfig, Segmenter, make_segmenter
from systems.perception.torchscript_segmenter import TorchScriptSegmenterConfig

SEGMENTER_KINDS = ("none", "ground_truth", "noisy", "remote", "torchscript")


@dataclasses.dataclass(kw_only=True)
class SegmenterSpec:
    kind: str = "none"  # one of SEGMENTER_KINDS (module doc)
    seed: int = 0  # the noisy segmenter's seed
    noisy: NoisySegmenterConfig = dataclasses.field(default_factory=NoisySegmenterConfig)  # kind "noisy"
    remote: RemoteSegmenterConfig = dataclasses.field(default_factory=RemoteSegmenterConfig)  # kind "remote"
    torchscript: TorchScriptSegmenterConfig = dataclasses.field(default_factory=TorchScriptSegmenterConfig)  # kind "torchscript"
    stage: AsyncSegmentationConfig = dataclasses.field(default_factory=AsyncSegmentationConfig)  # the asynchronous stage


def make_segmenter_from_spec(spec: SegmenterSpec) -> Segmenter | None:
    """The segmenter ``spec`` names, or None for kind "none"; ValueError for an unknown kind or a
    bad config (a missing model file, a malformed URL)."""
    if spec.kind == "none":
        return None
    if spec.kind in ("ground_truth", "noisy"):
        return make_segmenter(spec.kind, config=spec.noisy, seed=spec.seed)
    if spec.kind == "remote":
        from systems.perception.remote_segmenter import RemoteSegmenter

        return RemoteSegmenter(spec.remote)
    if spec.kind == "torchscript":
        from systems.perception.torchscript_segmenter import TorchScriptSegmenter

        return TorchScriptSegmenter(spec.torchscript)
    raise ValueError(f"unknown segmenter kind {spec.kind!r}; known: {', '.join(SEGMENTER_KINDS)}")
