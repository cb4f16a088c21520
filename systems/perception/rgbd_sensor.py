"""Simulated head camera: Drake's RgbdSensor (RenderEngineVtk) plus an RgbdFrame packer.

The sensor is attached to the Go2's `camera` frame (Drake camera axes: x right, y down,
z forward) and renders colour, depth and label images. :class:`RgbdFramePacker` samples them at
``rate_hz`` in a periodic unrestricted update (so the renderer only runs at the sensor rate, not
whenever something evaluates a port) and keeps the latest :class:`systems.types.RgbdFrame` in
its abstract state:

- rgb: uint8 (H, W, 3): by default (``color_mode="shaded_labels"``) NOT a colour render but
  computed from the label and depth images (category albedo x Lambertian shading with normals
  from depth: a stand-in that makes the simulation ~2x faster, see SensorConfig.color_mode);
  ``color_mode="render"`` gives VTK's colour render;
- depth: float32 metres, 0 where invalid (Drake reports 0 closer than depth_min and +inf beyond
  depth_max; both become 0);
- labels: int32 category ids (the render label of every scene geometry is its category id,
  scenes/drake_scene.py); Drake's reserved labels (kEmpty, kDoNotRender, kDontCare,
  kUnspecified, all >= 32764) become 0 (unknown). Labels cover the whole colour image
  (like a segmenter on RGB), including pixels beyond the depth range;
- the arrays of a frame are READ-ONLY (frames are shared, not copied, between the state and
  the output port); copy before modifying;
- K: ``params.camera.intrinsics(W, H)``: pixel (row i, col j) has its centre at
  (u, v) = (j + 0.5, i + 0.5) and the principal point is (W/2, H/2) (a symmetric image).
  RenderEngineVtk uses the same convention for CameraInfo's center: given K unchanged, its
  depth and labels agree with scenes.mesh.SceneRaycaster.render to 1e-6 m / 100 %
  (tests/test_sensor.py).

Optional depth noise (off by default) models a D435-like stereo camera: Gaussian noise with
sigma(z) = a * z^2 and random dropouts (pixels set to 0). It is drawn from a generator seeded by
(seed, frame index), so a Context (which holds the frame index) fully determines the images.
The Go2's own geometry has no perception role (systems/robot/go2_plant.py) and never appears.
"""

import dataclasses

import cv2
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (ClippingRange, ColorRenderCamera, DepthRange, DepthRenderCamera, LightParameter,
                              MakeRenderEngineVtk, RenderCameraCore, RenderEngineVtkParams, SceneGraph)
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Context, DiagramBuilder, LeafSystem, State
from pydrake.systems.sensors import CameraInfo, Image, PixelType, RgbdSensor

from models.go2.params import Go2Params
from scenes import categories
from systems.types import RgbdFrame

RESERVED_LABEL_MIN = 32764  # Drake's kDontCare, kDoNotRender, kEmpty, kUnspecified are >= this


@dataclasses.dataclass(kw_only=True)
class DepthNoiseConfig:
    enabled: bool = False  # off by default: the simulated depth is exact
    sigma_a: float = 0.005  # sigma(z) = sigma_a * z^2 (m); 2 cm at 2 m, like a D435 at ~1% RMS
    dropout: float = 0.01  # probability that a valid pixel is reported invalid (0)
    seed: int = 0  # noise of frame k is drawn from default_rng([seed, k])


@dataclasses.dataclass(kw_only=True)
class SensorConfig:
    width: int = 640  # px
    height: int = 480  # px
    rate_hz: float = 5.0  # frames per second of simulated time (DESIGN.md section 6)
    renderer_name: str = "vtk"  # SceneGraph renderer to use; added (VTK) if absent
    render_backend: str = ""  # RenderEngineVtkParams.backend: "" (platform default), "EGL", "GLX"
    color_near: float = 0.05  # m, colour/label clipping near plane
    color_far: float = 30.0  # m, colour/label clipping far plane
    headlight_intensity: float = 0.5  # directional light along the camera's view direction
    ceiling_light_intensity: float = 0.8  # directional light from above (world frame), lights floors
    depth_noise: DepthNoiseConfig = dataclasses.field(default_factory=DepthNoiseConfig)
    # Colour and label images are rendered at this fraction of the depth resolution and
    # upsampled (nearest) to it. 1.0 = all full resolution (default). 0.5 quarters the cost
    # of the label (and colour) pass at the price of label edges one low-resolution pixel
    # wide (BUILD_NOTES.md, "Rendering speed").
    color_scale: float = 1.0
    # Where the colour image comes from:
    # - "shaded_labels" (default): no colour render; the image is computed from the label and
    #   depth images: per-category albedo (scenes/categories.yaml) x Lambertian shading by the
    #   same two lights, with normals from the depth image. VTK's colour pass costs 3-4x its
    #   depth pass on a CPU (Mesa llvmpipe) and nothing in the navigator reads colour beyond
    #   display and the world-model request, so this is what makes the simulation's speed
    #   targets reachable (BUILD_NOTES.md, "Rendering speed"). A stand-in for a colour render:
    #   per-part shades of an object are lost and textures are never shown.
    # - "render": Drake/VTK's colour render (use for textured meshes, e.g. HM3D scans).
    color_mode: str = "shaded_labels"
    ambient: float = 0.25  # shaded_labels: light reaching a surface that faces neither light
    # World-frame direction the ceiling light travels (VTK's light and the shading use it).
    ceiling_light_direction: tuple[float, float, float] = (0.3, 0.2, -1.0)


# ------------------------------------------------------------------------------------------
# Pure functions.

def clean_depth(depth: np.ndarray, depth_min: float, depth_max: float) -> np.ndarray:
    """float32 metres with 0 wherever the value is non-finite or outside [depth_min, depth_max]."""
    d = np.asarray(depth, np.float32).reshape(depth.shape[0], depth.shape[1])
    ok = d >= depth_min  # False for NaN
    ok &= d <= depth_max  # False for +inf
    return np.where(ok, d, np.float32(0.0))


def clean_labels(labels: np.ndarray) -> np.ndarray:
    """int32 category ids; Drake's reserved labels (>= 32764) and negatives become 0."""
    raw = np.asarray(labels).reshape(labels.shape[0], labels.shape[1])
    lab = raw.astype(np.int32)
    bad = raw >= RESERVED_LABEL_MIN
    bad |= raw < 0
    lab[bad] = 0
    return lab


def rgba_to_rgb(rgba: np.ndarray) -> np.ndarray:
    """(H, W, 4) uint8 -> contiguous (H, W, 3) uint8 (OpenCV: ~100x faster than a numpy
    strided copy of 3 of 4 channels)."""
    rgba = np.ascontiguousarray(rgba, dtype=np.uint8)
    return cv2.cvtColor(rgba, cv2.COLOR_RGBA2RGB)


def add_depth_noise(depth: np.ndarray, cfg: DepthNoiseConfig, frame_index: int,
                    depth_min: float, depth_max: float) -> np.ndarray:
    """D435-like noise (sigma = a z^2) and dropout on the valid pixels; deterministic in
    (cfg.seed, frame_index). Pixels pushed outside the range become invalid (0)."""
    if not cfg.enabled:
        return depth
    rng = np.random.default_rng([int(cfg.seed) & 0xFFFFFFFF, int(frame_index)])
    valid = depth > 0
    noise = rng.standard_normal(depth.shape, dtype=np.float32)
    noise *= np.float32(cfg.sigma_a) * depth * depth
    noisy = depth + noise
    ok = valid & (rng.random(depth.shape, dtype=np.float32) >= cfg.dropout)
    ok &= noisy >= depth_min
    ok &= noisy <= depth_max
    return np.where(ok, noisy, np.float32(0.0))


@dataclasses.dataclass(frozen=True, kw_only=True)
class LabelShading:
    """What :func:`shade_labels` needs: per-category albedo and the lights."""

    albedo: np.ndarray  # (N, 3) float32 in [0, 1]; row = category id
    background: np.ndarray  # (3,) float32, colour where nothing is in view (label 0)
    ambient: float
    headlight: float  # intensity of the light travelling along the camera's +z
    ceiling: float  # intensity of the world-frame light
    ceiling_direction_W: np.ndarray  # (3,) unit vector the ceiling light travels along

    def __post_init__(self):
        # Per-channel (256,) uint8 OpenCV lookup tables: category id -> albedo, 0 -> background
        # (three 1-channel cv2.LUT calls are 2x faster than one on a 3-channel image).
        lut = np.zeros((256, 3), np.uint8)
        lut[:len(self.albedo)] = np.round(np.clip(self.albedo[:256], 0, 1) * 255)
        lut[0] = np.round(np.clip(self.background, 0, 1) * 255)
        object.__setattr__(self, "luts", tuple(np.ascontiguousarray(lut[:, c]) for c in range(3)))

    @staticmethod
    def from_config(config: "SensorConfig") -> "LabelShading":
        cats = categories.all_categories()
        if max(c.id for c in cats) > 255:
            raise ValueError("label shading supports category ids up to 255")
        albedo = np.zeros((max(c.id for c in cats) + 1, 3), np.float32)
        for c in cats:
            albedo[c.id] = c.color
        d = np.asarray(config.ceiling_light_direction, float)
        if not np.all(np.isfinite(d)) or np.linalg.norm(d) == 0:
            raise ValueError(f"ceiling_light_direction must be a non-zero vector (got {d})")
        return LabelShading(albedo=albedo, background=np.asarray(DEFAULT_CLEAR_COLOR, np.float32),
                            ambient=float(config.ambient), headlight=float(config.headlight_intensity),
                            ceiling=float(config.ceiling_light_intensity),
                            ceiling_direction_W=d / np.linalg.norm(d))


# Drake's RenderEngineVtkParams.default_clear_color (the colour render's background).
DEFAULT_CLEAR_COLOR = (204 / 255, 229 / 255, 1.0)


_BACK_DIFF = (np.array([[-1.0, 1.0, 0.0]], np.float32), np.array([[-1.0], [1.0], [0.0]], np.float32))
_FWD_DIFF = (np.array([[0.0, -1.0, 1.0]], np.float32), np.array([[0.0], [-1.0], [1.0]], np.float32))


def _one_sided_difference(z: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel, along ``axis`` (1 = columns, 0 = rows), the one-sided depth difference of
    smaller magnitude (backward z[i] - z[i-1] or forward z[i+1] - z[i]), so a pixel next to a
    depth edge takes the slope of its own surface, and the depth of the neighbour it used. The
    first and last pixels use the inward side. OpenCV, not numpy: this runs on every frame and
    np.diff / np.where cost ~10x more."""
    k = 0 if axis == 1 else 1
    back = cv2.filter2D(z, cv2.CV_32F, _BACK_DIFF[k], borderType=cv2.BORDER_REPLICATE)
    fwd = cv2.filter2D(z, cv2.CV_32F, _FWD_DIFF[k], borderType=cv2.BORDER_REPLICATE)
    if axis == 1:  # the replicated border makes the outward difference 0
        back[:, 0], fwd[:, -1] = np.inf, np.inf
    else:
        back[0], fwd[-1] = np.inf, np.inf
    use_back = cv2.compare(np.abs(back), np.abs(fwd), cv2.CMP_LT)
    diff, neighbour = fwd.copy(), z + fwd
    cv2.copyTo(back, use_back, diff)
    cv2.copyTo(z - back, use_back, neighbour)
    return diff, neighbour


def _raw_normal(depth: np.ndarray, K: np.ndarray):
    """Unnormalised camera-frame normals facing the camera, (nx, ny, nz) each (H, W) float32,
    and 1 / |n| (0 where the depth is invalid).

    The normal is the cross product of the chords to the chosen neighbours along u and v, so it
    is exact for planes. With x = (u - cx) / fx, y = (v - cy) / fy, depth differences du, dv and
    neighbour depths z_u, z_v (a = z_u / fx, b = z_v / fy), the chords are
    (x du + a, y du, du) and (x dv, y dv + b, dv); minus their cross product is
    (b du, a dv, -(a b + x b du + y a dv)).
    """
    z = np.ascontiguousarray(depth, np.float32)
    h, w = z.shape
    du, zu = _one_sided_difference(z, 1)
    dv, zv = _one_sided_difference(z, 0)
    x = (np.arange(w, dtype=np.float32) + np.float32(0.5 - K[0, 2])) / np.float32(K[0, 0])
    y = (np.arange(h, dtype=np.float32) + np.float32(0.5 - K[1, 2])) / np.float32(K[1, 1])
    zu *= np.float32(1.0 / K[0, 0])  # a
    zv *= np.float32(1.0 / K[1, 1])  # b
    nx = zv * du
    ny = zu * dv
    nz = zu * zv
    nz += x[None, :] * nx
    nz += y[:, None] * ny
    np.negative(nz, out=nz)
    norm2 = nx * nx
    norm2 += ny * ny
    norm2 += nz * nz
    np.maximum(norm2, np.float32(1e-24), out=norm2)
    inv = (z > 0).astype(np.float32)
    inv /= np.sqrt(norm2)
    return nx, ny, nz, inv


def depth_normals(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Unit surface normals (H, W, 3) in the camera frame from a depth image, facing the camera
    (n . P < 0 for the back-projected point P); (0, 0, 0) where the depth is invalid (0).
    Along each image axis the depth slope is the one-sided difference of smaller magnitude."""
    nx, ny, nz, inv = _raw_normal(depth, K)
    return np.stack([nx * inv, ny * inv, nz * inv], axis=-1)


def shade_labels(labels: np.ndarray, depth: np.ndarray, K: np.ndarray, R_WC: np.ndarray,
                 shading: LabelShading) -> np.ndarray:
    """(H, W, 3) uint8 colour image from category labels and depth (same size):
    albedo[label] x (ambient + sum of Lambertian terms of the headlight and the ceiling light).
    Pixels with a label but no valid depth (beyond the depth range) are shaded as if facing the
    camera; label 0 (nothing in view) gets the background colour.
    """
    lab8 = np.clip(np.asarray(labels), 0, 255).astype(np.uint8)
    nx, ny, nz, inv = _raw_normal(depth, K)
    # Lambert terms on the unnormalised normal, divided by |n| once. The headlight travels
    # along +z_C, so it lights surfaces with n_z < 0.
    light = np.maximum(-nz, 0)
    light *= np.float32(shading.headlight)
    if shading.ceiling > 0:
        l_C = (np.asarray(R_WC, float).T @ shading.ceiling_direction_W).astype(np.float32)
        nx *= -l_C[0]
        nx -= ny * l_C[1]
        nx -= nz * l_C[2]  # nx is now -(n . l)
        np.maximum(nx, 0, out=nx)
        nx *= np.float32(shading.ceiling)
        light += nx
    light *= inv
    light += np.float32(shading.ambient)
    light[inv == 0] = np.float32(shading.ambient + shading.headlight)  # beyond the depth range
    light[lab8 == 0] = 1.0  # the background colour, unshaded
    albedo = cv2.merge([cv2.LUT(lab8, lut) for lut in shading.luts])
    return cv2.multiply(albedo, cv2.cvtColor(light, cv2.COLOR_GRAY2RGB), dtype=cv2.CV_8U)


def pack_frame(rgba: np.ndarray | None, depth: np.ndarray, labels: np.ndarray, *, K: np.ndarray,
               X_WC: np.ndarray, timestamp: float, depth_min: float, depth_max: float,
               noise: DepthNoiseConfig, frame_index: int, source: str = "sim_vtk",
               shading: LabelShading | None = None) -> RgbdFrame:
    """Raw renderer images -> a clean RgbdFrame (copies; never aliases the renderer's buffers).

    ``rgba`` None: the colour image is :func:`shade_labels` of the (noise-free) depth and the
    labels, which ``shading`` must then give.
    """
    d = clean_depth(depth, depth_min, depth_max)
    lab = clean_labels(labels)
    size = (d.shape[1], d.shape[0])
    if lab.shape != d.shape:  # labels (and colour) rendered at a reduced resolution
        lab = cv2.resize(lab, size, interpolation=cv2.INTER_NEAREST)
    if rgba is None:
        if shading is None:
            raise ValueError("pack_frame: no colour image and no shading to compute one")
        rgb = shade_labels(lab, d, K, np.asarray(X_WC, float)[:3, :3], shading)
    else:
        rgb = rgba_to_rgb(rgba)
        if rgb.shape[:2] != d.shape:
            rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_NEAREST)
    d = add_depth_noise(d, noise, frame_index, depth_min, depth_max)
    frame = RgbdFrame(rgb=rgb,
                      depth=d, labels=lab, K=np.array(K, float),
                      X_WC=np.array(X_WC, float), timestamp=float(timestamp), source=source)
    for a in (frame.rgb, frame.depth, frame.labels, frame.K, frame.X_WC):
        a.flags.writeable = False
    return frame


def render_params(config: SensorConfig) -> RenderEngineVtkParams:
    """VTK parameters: a camera headlight plus a light from above (Drake's default headlight
    alone leaves a floor seen at grazing angles black)."""
    lights = []
    if config.headlight_intensity > 0:
        lights.append(LightParameter(type="directional", frame="camera", direction=[0.0, 0.0, 1.0],
                                     intensity=config.headlight_intensity))
    if config.ceiling_light_intensity > 0:
        lights.append(LightParameter(type="directional", frame="world",
                                     direction=list(config.ceiling_light_direction),
                                     intensity=config.ceiling_light_intensity))
    return RenderEngineVtkParams(lights=lights, backend=config.render_backend)


@dataclasses.dataclass(frozen=True)
class _FrameHolder:
    """Immutable holder of a frame in abstract state. Drake clones abstract state with
    copy.deepcopy on every update; the frame's arrays are read-only, so sharing is safe and
    cloning is free."""

    frame: RgbdFrame

    def __deepcopy__(self, memo):
        return self


# ------------------------------------------------------------------------------------------
# Systems.

class RgbdFramePacker(LeafSystem):
    """Samples the RgbdSensor images at a fixed rate into an RgbdFrame held in abstract state.

    Input ports: color_image (ImageRgba8U; only without ``shading``), depth_image_32f
      (ImageDepth32F), label_image (ImageLabel16I), X_WC (RigidTransform; the sensor's
      body_pose_in_world)
    Output ports: rgbd (RgbdFrame; the latest sample, timestamp < 0 before the first)
    State: abstract [the latest RgbdFrame, in an immutable holder], discrete [frame index]
    """

    def __init__(self, *, K: np.ndarray, rate_hz: float, depth_min: float, depth_max: float,
                 noise: DepthNoiseConfig | None = None, width: int = 640, height: int = 480,
                 color_width: int | None = None, color_height: int | None = None,
                 shading: LabelShading | None = None):
        """``shading`` given: no colour input; the colour image is shade_labels(labels, depth)."""
        super().__init__()
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0 (got {rate_hz})")
        self._K = np.array(K, float)
        self._range = (float(depth_min), float(depth_max))
        self._noise = DepthNoiseConfig() if noise is None else noise
        self._shading = shading
        self._color = None if shading is not None else self.DeclareAbstractInputPort(
            "color_image", AbstractValue.Make(Image[PixelType.kRgba8U](color_width or width, color_height or height)))
        self._depth = self.DeclareAbstractInputPort(
            "depth_image_32f", AbstractValue.Make(Image[PixelType.kDepth32F](width, height)))
        self._label = self.DeclareAbstractInputPort(
            "label_image", AbstractValue.Make(Image[PixelType.kLabel16I](color_width or width, color_height or height)))
        self._X_WC = self.DeclareAbstractInputPort("X_WC", AbstractValue.Make(RigidTransform()))
        self._frame_state = self.DeclareAbstractState(AbstractValue.Make(_FrameHolder(RgbdFrame())))
        self._count_state = self.DeclareDiscreteState(1)
        period = 1.0 / float(rate_hz)
        # A frame at initialization (t0), then every period after it.
        self.DeclareInitializationUnrestrictedUpdateEvent(self._sample)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, period, self._sample)
        self.DeclareAbstractOutputPort("rgbd", lambda: AbstractValue.Make(RgbdFrame()), self._calc_rgbd,
                                       {self.abstract_state_ticket(self._frame_state)})

    def _calc_rgbd(self, context: Context, output):
        # A fresh (shallow) RgbdFrame sharing the read-only arrays of the stored frame.
        frame = context.get_abstract_state(int(self._frame_state)).get_value().frame
        output.set_value(dataclasses.replace(frame))

    def _sample(self, context: Context, state: State):
        k = int(context.get_discrete_state(self._count_state).GetAtIndex(0))
        frame = pack_frame(
            None if self._color is None else self._color.Eval(context).data,
            self._depth.Eval(context).data, self._label.Eval(context).data, K=self._K,
            X_WC=self._X_WC.Eval(context).GetAsMatrix4(), timestamp=context.get_time(),
            depth_min=self._range[0], depth_max=self._range[1], noise=self._noise, frame_index=k,
            shading=self._shading)
        state.get_mutable_abstract_state(int(self._frame_state)).set_value(_FrameHolder(frame))
        state.get_mutable_discrete_state(self._count_state).SetAtIndex(0, k + 1)


@dataclasses.dataclass(kw_only=True)
class SensorHandles:
    sensor: RgbdSensor  # Drake's sensor (ports color_image, depth_image_32f, label_image, ...)
    packer: RgbdFramePacker  # output `rgbd`
    K: np.ndarray  # project intrinsics (principal point W/2, H/2)


def color_size(config: SensorConfig) -> tuple[int, int]:
    """(width, height) of the colour / label render."""
    s = float(config.color_scale)
    if not 0 < s <= 1:
        raise ValueError(f"color_scale must be in (0, 1] (got {s})")
    return max(1, int(round(config.width * s))), max(1, int(round(config.height * s)))


COLOR_MODES = ("shaded_labels", "render")


def shading_of(config: SensorConfig) -> LabelShading | None:
    """The packer's label shading for ``config.color_mode`` (None = use the colour render)."""
    if config.color_mode not in COLOR_MODES:
        raise ValueError(f"color_mode must be one of {COLOR_MODES} (got {config.color_mode!r})")
    return LabelShading.from_config(config) if config.color_mode == "shaded_labels" else None


def camera_models(params: Go2Params, config: SensorConfig) -> tuple[ColorRenderCamera, DepthRenderCamera]:
    """Drake colour and depth camera models of the head camera at the configured resolution."""
    w, h = int(config.width), int(config.height)
    K = params.camera.intrinsics(w, h)
    info = CameraInfo(width=w, height=h, focal_x=K[0, 0], focal_y=K[1, 1],
                      center_x=K[0, 2], center_y=K[1, 2])
    cw, ch = color_size(config)
    Kc = params.camera.intrinsics(cw, ch)
    color_info = CameraInfo(width=cw, height=ch, focal_x=Kc[0, 0], focal_y=Kc[1, 1],
                            center_x=Kc[0, 2], center_y=Kc[1, 2])
    dmin, dmax = params.camera.depth_min, params.camera.depth_max
    color_core = RenderCameraCore(config.renderer_name, color_info,
                                  ClippingRange(config.color_near, config.color_far), RigidTransform())
    depth_core = RenderCameraCore(config.renderer_name, info,
                                  ClippingRange(min(0.5 * dmin, config.color_near), 1.1 * dmax),
                                  RigidTransform())
    return (ColorRenderCamera(color_core, show_window=False),
            DepthRenderCamera(depth_core, DepthRange(dmin, dmax)))


def AddRgbdSensor(builder: DiagramBuilder, scene_graph: SceneGraph, plant: MultibodyPlant,
                  params: Go2Params, config: SensorConfig | None = None,
                  frame_name: str = "camera") -> SensorHandles:
    """Adds a VTK renderer (if absent), an RgbdSensor on the Go2 camera frame and the packer.

    The plant must be finalized (the camera frame is looked up by name).
    """
    config = SensorConfig() if config is None else config
    if config.width <= 0 or config.height <= 0:
        raise ValueError(f"sensor resolution must be positive (got {config.width}x{config.height})")
    if not scene_graph.HasRenderer(config.renderer_name):
        scene_graph.AddRenderer(config.renderer_name,
                                MakeRenderEngineVtk(render_params(config)))
    frame = plant.GetFrameByName(frame_name)
    parent_id = plant.GetBodyFrameIdOrThrow(frame.body().index())
    X_PC = frame.GetFixedPoseInBodyFrame()
    color_camera, depth_camera = camera_models(params, config)
    sensor = builder.AddNamedSystem("rgbd_sensor",
                                    RgbdSensor(parent_id, X_PC, color_camera, depth_camera))
    builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
    K = params.camera.intrinsics(config.width, config.height)
    shading = shading_of(config)
    packer = builder.AddNamedSystem("rgbd_packer", RgbdFramePacker(
        K=K, rate_hz=config.rate_hz, depth_min=params.camera.depth_min,
        depth_max=params.camera.depth_max, noise=config.depth_noise,
        width=config.width, height=config.height, color_width=color_size(config)[0],
        color_height=color_size(config)[1], shading=shading))
    if shading is None:  # colour_mode "render"; otherwise the colour pass never runs
        builder.Connect(sensor.color_image_output_port(), packer.GetInputPort("color_image"))
    builder.Connect(sensor.depth_image_32F_output_port(), packer.GetInputPort("depth_image_32f"))
    builder.Connect(sensor.label_image_output_port(), packer.GetInputPort("label_image"))
    builder.Connect(sensor.body_pose_in_world_output_port(), packer.GetInputPort("X_WC"))
    return SensorHandles(sensor=sensor, packer=packer, K=K)
