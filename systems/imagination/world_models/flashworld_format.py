"""FlashWorld's request format on the wire, and the frame conversions at that boundary (DESIGN §4, §8).

This module is the only place where OpenGL camera axes appear. Everything else in the project
uses Drake's camera axes (x right, y down, z forward) and the local frame Ŵ = the current camera
frame (systems/imagination/world_models/base.py).

Request (``POST /imagine``, JSON, UTF-8)
----------------------------------------
FlashWorld's own fields, as read by imlixinyang/FlashWorld ``app.py`` / ``cli.py``
(``process_generation_request``) and ``utils.py``:

=================  ==============================================================================
field              meaning
=================  ==============================================================================
``image_prompt``   the current RGB as a data URL ``data:image/png;base64,...`` (or jpeg), or bare
                   base64. FlashWorld splits at the first ``,`` and base64-decodes; it also
                   accepts a server-side file path, which this service refuses (no file access).
``text_prompt``    free text (FlashWorld prepends ``"[Static] "``); e.g. the instruction.
``resolution``     ``[n_frames, H, W]`` of the generation; the paper uses ``[24, 480, 704]``.
                   FlashWorld centre-crops/resizes the image to H x W and rescales fx, fy, cx, cy
                   with it; if ``len(cameras) != n_frames`` it resamples the cameras along their
                   index (slerp / lerp, t in [0, 1]), so camera 0 and the last camera are kept.
``image_index``    which camera the image was taken from; this service requires 0.
``cameras``        list of ``{position: [x, y, z], quaternion: [w, x, y, z], fx, fy, cx, cy}``:
                   camera-to-world poses, quaternion real first (FlashWorld's
                   ``quaternion_to_matrix`` unpacks ``r, i, j, k``), OpenGL camera axes (its
                   ``create_rays`` casts rays along -z with y up), intrinsics in pixels of the
                   *input* image with pixel centres at ``i + 0.5`` (the project's convention too).
                   FlashWorld re-expresses all cameras relative to camera 0 and normalises the
                   translation scale, so its output lives in camera 0's OpenGL frame.
=================  ==============================================================================

This project sends camera 0 = the current view (the identity: Ŵ expressed in OpenGL axes)
followed by the N trajectory poses ``X_ŴC_k`` (so ``len(cameras) = 1 + N``), and adds optional
fields that FlashWorld ignores:

=================  ==============================================================================
``depth``          ``{encoding: "f32" | "png16", shape: [H, W], data: base64, scale}``: "f32" is
                   little-endian float32 metres, row-major; "png16" is a 16-bit PNG with
                   metres = value * scale (default 0.001, i.e. mm). 0 / non-finite = invalid.
``labels``         ``{encoding: "i32" | "png16", shape: [H, W], data: base64}`` category ids.
``intrinsics``     3 x 3 K of the RGB-D image (defaults to camera 0's fx, fy, cx, cy; if given it
                   must agree with them).
``X_WC``           4 x 4 pose (row-major) of camera 0 in the world W, **Drake** camera axes (the
                   layout backend uses its gravity direction; oracles use all of it).
``seed``, ``kind``, ``traj_id``   as in ImaginationRequest.
=================  ==============================================================================

Response
--------
``200``: ``application/octet-stream``, a binary little-endian 3DGS PLY in FlashWorld's layout
(x y z [nx ny nz] f_dc_0..26 opacity scale_0..2 rot_0..3, SH channel-minor) **in camera 0's
OpenGL frame** (what FlashWorld itself outputs, so a FlashWorld adapter forwards its export
untouched), optionally with the project's extra properties ``label`` (int) and ``confidence``
(float). Headers ``X-World-Model-*`` carry the backend's name, is_oracle flag and wall time.
Errors: JSON ``{"detail": "..."}`` with 400 / 401 / 403 / 408 / 413 / 422 / 500 / 503 / 504.

Frames
------
With F = diag(1, -1, -1) (a rotation by pi about x, det +1):

* camera axes, same world: ``R_W_CGL = R_W_CDrake · F``  (the brief's R_GL = R_Drake · F);
* Ŵ itself is re-expressed in camera 0's OpenGL axes, so a pose in Ŵ becomes
  ``X_GL = F4 · X_Drake · F4`` (R -> F R F, t -> F t) and camera 0 stays the identity, which is
  what FlashWorld normalises to anyway;
* points: ``p_ŴGL = F p_ŴDrake``; Gaussian rotations: ``R -> F R F`` (quaternion
  (w, x, y, z) -> (w, x, -y, -z)); SH coefficients change sign where the basis function is odd
  in (y, z) (see ``SH_SIGNS_GL_TO_DRAKE``).
"""

from __future__ import annotations

import base64
import dataclasses
import json
from typing import Annotated, Literal, Optional

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from systems.gaussians import SOURCE_IMG, Gaussians, make_gaussians
from systems.image_codec import RequestError, decode_image, decode_png, depth_to_png16_mm, encode_image_data_url
from systems.image_codec import b64decode as _b64
from systems.image_codec import encode_png as _encode_png
from systems.imagination.world_models.base import ImaginationRequest
from systems.imagination.world_models.ply_io import PlyFormatError, SplatCloud, read_ply, to_ply_bytes

__all__ = [
    "F", "FLASHWORLD_RESOLUTION", "RequestLimits", "RequestError", "DecodedRequest",
    "pose_drake_to_gl", "pose_gl_to_drake", "points_drake_to_gl", "points_gl_to_drake",
    "camera_axes_drake_to_gl", "camera_axes_gl_to_drake", "quat_wxyz_from_matrix",
    "matrix_from_quat_wxyz", "splat_cloud_gl_to_drake", "encode_request", "decode_request",
    "gaussians_to_ply_bytes", "ply_bytes_to_gaussians", "PLY_FRAME_COMMENT",
]

F = np.diag([1.0, -1.0, -1.0])  # Drake camera axes <-> OpenGL camera axes (its own inverse)
_F4 = np.diag([1.0, -1.0, -1.0, 1.0])
FLASHWORLD_RESOLUTION = (24, 480, 704)  # paper App. A: 24 key frames, 480 x 704
PLY_FRAME_COMMENT = "frame What_opengl: camera 0 of the request, x right, y up, -z forward"

# SH coefficient k (0 = DC, 3DGS / FlashWorld basis order) changes sign under (x, y, z) ->
# (x, -y, -z) when its basis polynomial is odd in (y, z) jointly. Degrees 0..3.
SH_SIGNS_GL_TO_DRAKE = np.array(
    [1,                                   # 1
     -1, -1, 1,                           # y, z, x
     -1, 1, 1, -1, 1,                     # xy, yz, 3z^2-1, xz, x^2-y^2
     -1, 1, -1, -1, 1, -1, 1],            # y(3x^2-y^2), xyz, y(5z^2-1), z(5z^2-3), x(5z^2-1), z(x^2-y^2), x(x^2-3y^2)
    np.float32)


# ---------------------------------------------------------------------------------- frames


def pose_drake_to_gl(X: np.ndarray) -> np.ndarray:
    """(…, 4, 4) poses of Drake-axes cameras in Ŵ (Drake) -> OpenGL-axes cameras in Ŵ (OpenGL)."""
    return _F4 @ np.asarray(X, float) @ _F4


def pose_gl_to_drake(X: np.ndarray) -> np.ndarray:
    """Inverse of :func:`pose_drake_to_gl` (the same map: F4 is its own inverse)."""
    return _F4 @ np.asarray(X, float) @ _F4


def camera_axes_drake_to_gl(R_WC: np.ndarray) -> np.ndarray:
    """Rotation of a camera in an unchanged world frame: R_W_CGL = R_W_CDrake · F."""
    return np.asarray(R_WC, float) @ F


def camera_axes_gl_to_drake(R_WC: np.ndarray) -> np.ndarray:
    return np.asarray(R_WC, float) @ F


def points_drake_to_gl(p: np.ndarray) -> np.ndarray:
    """(N, 3) points in Ŵ (Drake axes) -> Ŵ (OpenGL axes): y and z change sign."""
    return np.asarray(p, float) * np.array([1.0, -1.0, -1.0])


points_gl_to_drake = points_drake_to_gl  # F is its own inverse


def quat_wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    """(…, 3, 3) rotation matrices -> unit quaternions (…, 4), real first, w >= 0 (Shepperd)."""
    R = np.asarray(R, float)
    m = R.reshape(-1, 3, 3)
    tr = np.trace(m, axis1=1, axis2=2)
    cand = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    k = np.argmax(cand, axis=1)
    q = np.empty((len(m), 4))
    for i in range(len(m)):
        a = m[i]
        if k[i] == 0:
            s = 2.0 * np.sqrt(max(1.0 + tr[i], 1e-300))
            q[i] = [0.25 * s, (a[2, 1] - a[1, 2]) / s, (a[0, 2] - a[2, 0]) / s, (a[1, 0] - a[0, 1]) / s]
        elif k[i] == 1:
            s = 2.0 * np.sqrt(max(1.0 + a[0, 0] - a[1, 1] - a[2, 2], 1e-300))
            q[i] = [(a[2, 1] - a[1, 2]) / s, 0.25 * s, (a[0, 1] + a[1, 0]) / s, (a[0, 2] + a[2, 0]) / s]
        elif k[i] == 2:
            s = 2.0 * np.sqrt(max(1.0 + a[1, 1] - a[0, 0] - a[2, 2], 1e-300))
            q[i] = [(a[0, 2] - a[2, 0]) / s, (a[0, 1] + a[1, 0]) / s, 0.25 * s, (a[1, 2] + a[2, 1]) / s]
        else:
            s = 2.0 * np.sqrt(max(1.0 + a[2, 2] - a[0, 0] - a[1, 1], 1e-300))
            q[i] = [(a[1, 0] - a[0, 1]) / s, (a[0, 2] + a[2, 0]) / s, (a[1, 2] + a[2, 1]) / s, 0.25 * s]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1.0
    return q.reshape(R.shape[:-2] + (4,))


def matrix_from_quat_wxyz(q: np.ndarray) -> np.ndarray:
    """(…, 4) quaternions, real first (normalised here; must be non-zero) -> (…, 3, 3)."""
    q = np.asarray(q, float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    R = np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1)
    return R.reshape(q.shape[:-1] + (3, 3))


def splat_cloud_gl_to_drake(cloud: SplatCloud) -> SplatCloud:
    """A SplatCloud in Ŵ (OpenGL axes) -> Ŵ (Drake axes): means, rotations and SH (deg <= 3)."""
    sign = np.array([1.0, -1.0, -1.0], np.float32)
    rest = None
    if cloud.sh_rest is not None:
        k = cloud.sh_rest.shape[1]
        if k > len(SH_SIGNS_GL_TO_DRAKE) - 1:
            raise ValueError(f"SH degree > 3 (K={k}) is not supported by the frame conversion")
        rest = cloud.sh_rest * SH_SIGNS_GL_TO_DRAKE[1:1 + k, None]
    return SplatCloud(
        means=cloud.means * sign, sh_dc=cloud.sh_dc.copy(), opacity_logit=cloud.opacity_logit.copy(),
        log_scales=cloud.log_scales.copy(),
        quats_wxyz=cloud.quats_wxyz * np.array([1.0, 1.0, -1.0, -1.0], np.float32),
        sh_rest=rest, normals=None if cloud.normals is None else cloud.normals * sign,
        extras=dict(cloud.extras), info=dict(cloud.info, frame="What_drake"))


# ---------------------------------------------------------------------------------- schema

_Finite = Annotated[float, Field(allow_inf_nan=False)]
_Coord = Annotated[float, Field(allow_inf_nan=False, ge=-1e4, le=1e4)]
_Pixels = Annotated[float, Field(allow_inf_nan=False, ge=-1e5, le=1e5)]
_Focal = Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=1e6)]


class _Strict(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid")


class CameraJSON(_Strict):
    position: tuple[_Coord, _Coord, _Coord]
    quaternion: tuple[_Finite, _Finite, _Finite, _Finite]  # w, x, y, z
    fx: _Focal
    fy: _Focal
    cx: _Pixels
    cy: _Pixels


class ArrayJSON(_Strict):
    encoding: Literal["f32", "i32", "png16"]
    shape: tuple[Annotated[int, Field(ge=1, le=8192)], Annotated[int, Field(ge=1, le=8192)]]
    data: str
    scale: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=1e3)] = 0.001  # png16 depth: m per unit


class ImagineJSON(_Strict):
    image_prompt: Optional[str] = None
    text_prompt: Annotated[str, Field(max_length=4096)] = ""
    resolution: tuple[Annotated[int, Field(ge=1, le=256)], Annotated[int, Field(ge=32, le=4096)],
                      Annotated[int, Field(ge=32, le=4096)]] = FLASHWORLD_RESOLUTION
    image_index: Annotated[int, Field(ge=0, le=1024)] = 0
    cameras: list[CameraJSON]
    depth: Optional[ArrayJSON] = None
    labels: Optional[ArrayJSON] = None
    intrinsics: Optional[tuple[tuple[_Finite, _Finite, _Finite], tuple[_Finite, _Finite, _Finite],
                               tuple[_Finite, _Finite, _Finite]]] = None
    X_WC: Optional[tuple[tuple[_Finite, _Finite, _Finite, _Finite], tuple[_Finite, _Finite, _Finite, _Finite],
                         tuple[_Finite, _Finite, _Finite, _Finite], tuple[_Finite, _Finite, _Finite, _Finite]]] = None
    seed: Annotated[int, Field(ge=0, le=2**63 - 1)] = 0
    kind: Annotated[str, Field(max_length=16)] = ""
    traj_id: Annotated[int, Field(ge=-1, le=32767)] = 0


@dataclasses.dataclass(kw_only=True)
class RequestLimits:
    max_cameras: int = 128  # 1 current view + up to 127 trajectory poses
    max_side: int = 4096  # largest image side, pixels
    max_extent_m: float = 25.0  # largest |position| (the layout backend's MAX_TRAJECTORY_EXTENT)
    require_depth: bool = True  # the backend needs depth (False for a FlashWorld adapter)
    require_pose: bool = True  # the backend needs X_WC (the layout's gravity, oracles)


@dataclasses.dataclass(kw_only=True)
class DecodedRequest:
    request: ImaginationRequest  # in Ŵ (Drake axes), ready for any local backend
    resolution: tuple[int, int, int]
    cameras_gl: np.ndarray  # (1 + N, 4, 4) camera-to-Ŵ poses in OpenGL axes, camera 0 = identity
    intrinsics_px: np.ndarray  # (1 + N, 4) fx, fy, cx, cy per camera (input pixels)
    has_depth: bool
    has_pose: bool
    # FlashWorld's own five fields exactly as received (image_prompt, text_prompt, resolution,
    # image_index, cameras), for an adapter that calls FlashWorld's process_generation_request.
    flashworld: dict = dataclasses.field(default_factory=dict)


# ---------------------------------------------------------------------------------- encoding


def _decode_image(prompt: str, limits: RequestLimits, what: str = "image_prompt") -> np.ndarray:
    return decode_image(prompt, limits.max_side, what)


def _decode_array(a: ArrayJSON, name: str, allowed: tuple[str, ...], limits: RequestLimits) -> np.ndarray:
    if a.encoding not in allowed:
        raise RequestError(422, f"{name}.encoding must be one of {allowed}, got {a.encoding!r}")
    h, w = a.shape
    if h > limits.max_side or w > limits.max_side:
        raise RequestError(422, f"{name}.shape {list(a.shape)} exceeds {limits.max_side} per side")
    blob = _b64(a.data, f"{name}.data")
    if a.encoding in ("f32", "i32"):
        if len(blob) != 4 * h * w:
            raise RequestError(422, f"{name}.data has {len(blob)} bytes, expected {4 * h * w} for "
                                    f"{a.encoding} of shape [{h}, {w}]")
        arr = np.frombuffer(blob, "<f4" if a.encoding == "f32" else "<i4").reshape(h, w)
        return arr.astype(np.float32 if a.encoding == "f32" else np.int32)
    return decode_png(blob, (h, w), np.uint16, f"{name}: png16 data")


def _encode_parts(request: ImaginationRequest, resolution, image_format: str, jpeg_quality: int,
                  depth_encoding: str):
    """(rest, image data URL, depth meta, depth base64, labels meta | None, labels base64 | None);
    the large fields stay ASCII bytes so that the body is spliced, not re-escaped by json."""
    image = encode_image_data_url(request.rgb, image_format, jpeg_quality)
    K = np.asarray(request.K, float)
    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    poses = np.concatenate([np.eye(4)[None], np.asarray(request.X_WhatC, float)], axis=0)
    X_gl = pose_drake_to_gl(poses)
    q = quat_wxyz_from_matrix(X_gl[:, :3, :3])
    cameras = [{"position": [float(v) for v in X_gl[i, :3, 3]], "quaternion": [float(v) for v in q[i]],
                "fx": fx, "fy": fy, "cx": cx, "cy": cy} for i in range(len(X_gl))]
    depth = np.asarray(request.depth, np.float32)
    h, w = depth.shape
    if depth_encoding == "f32":
        dmeta = {"encoding": "f32", "shape": [h, w]}
        dblob = base64.b64encode(np.ascontiguousarray(depth, "<f4").tobytes())
    elif depth_encoding == "png16":
        mm = depth_to_png16_mm(depth)
        dmeta = {"encoding": "png16", "shape": [h, w], "scale": 0.001}
        dblob = base64.b64encode(_encode_png(mm))
    else:
        raise ValueError(f"depth_encoding must be 'f32' or 'png16', got {depth_encoding!r}")
    lmeta = lblob = None
    if request.labels is not None:
        lab = np.asarray(request.labels)
        if lab.size and lab.min() >= 0 and lab.max() <= 65535:  # the usual case: a small PNG
            lmeta = {"encoding": "png16", "shape": list(lab.shape)}
            lblob = base64.b64encode(_encode_png(np.ascontiguousarray(lab, np.uint16)))
        else:
            lmeta = {"encoding": "i32", "shape": list(lab.shape)}
            lblob = base64.b64encode(np.ascontiguousarray(lab, "<i4").tobytes())
    rest = {
        "text_prompt": str(request.text_prompt or ""),
        "resolution": [int(v) for v in resolution],
        "image_index": 0,
        "cameras": cameras,
        "intrinsics": K.tolist(),
        "X_WC": np.asarray(request.X_WC, float).tolist(),
        "seed": int(request.seed),
        "kind": str(request.kind),
        "traj_id": int(request.traj_id),
    }
    return rest, image, dmeta, dblob, lmeta, lblob


def encode_request(request: ImaginationRequest, *, resolution=FLASHWORLD_RESOLUTION,
                   image_format: str = "png", jpeg_quality: int = 95, depth_encoding: str = "png16") -> dict:
    """The JSON body (as a dict) for one trajectory: camera 0 = the current view (identity), then
    the trajectory poses X_ŴC_k, all as OpenGL camera-to-Ŵ poses (see the module docstring)."""
    rest, image, dmeta, dblob, lmeta, lblob = _encode_parts(request, resolution, image_format,
                                                            jpeg_quality, depth_encoding)
    body = {"image_prompt": image.decode("ascii"), **rest,
            "depth": dict(dmeta, data=dblob.decode("ascii"))}
    if lmeta is not None:
        body["labels"] = dict(lmeta, data=lblob.decode("ascii"))
    return body


def encode_request_bytes(request: ImaginationRequest, *, resolution=FLASHWORLD_RESOLUTION,
                         image_format: str = "png", jpeg_quality: int = 95,
                         depth_encoding: str = "png16") -> bytes:
    """:func:`encode_request` as UTF-8 JSON bytes (the same document; base64 is spliced in)."""
    rest, image, dmeta, dblob, lmeta, lblob = _encode_parts(request, resolution, image_format,
                                                            jpeg_quality, depth_encoding)

    def dumps(obj) -> bytes:
        return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode("utf-8")

    parts = [b'{"image_prompt":"', image, b'","depth":', dumps(dmeta)[:-1], b',"data":"', dblob, b'"}']
    if lmeta is not None:
        parts += [b',"labels":', dumps(lmeta)[:-1], b',"data":"', lblob, b'"}']
    parts += [b",", dumps(rest)[1:]]
    return b"".join(parts)


def _first_error(e: ValidationError) -> str:
    parts = []
    for err in e.errors()[:5]:
        loc = ".".join(str(x) for x in err.get("loc", ())) or "body"
        parts.append(f"{loc}: {err.get('msg', 'invalid')}")
    more = f" (+{e.error_count() - 5} more)" if e.error_count() > 5 else ""
    return "; ".join(parts) + more


def decode_request(body: bytes, limits: RequestLimits | None = None) -> DecodedRequest:
    """Validates a request body and builds the ImaginationRequest in Ŵ (Drake axes).

    Raises RequestError(400) for a body that is not a JSON object, RequestError(422) for a
    well-formed JSON that breaks the schema (with the field path and the reason)."""
    limits = limits or RequestLimits()
    try:
        msg = ImagineJSON.model_validate_json(body)
    except ValidationError as e:
        kinds = {err.get("type") for err in e.errors()}
        if kinds & {"json_invalid", "json_type"} or (kinds == {"model_type"}):
            raise RequestError(400, "body is not a JSON object: " + _first_error(e)) from None
        raise RequestError(422, _first_error(e)) from None
    n = len(msg.cameras)
    if n < 2:
        raise RequestError(422, f"cameras: need the current view (camera 0) and at least one "
                                f"trajectory pose, got {n}")
    if n > limits.max_cameras:
        raise RequestError(422, f"cameras: {n} cameras exceed the limit {limits.max_cameras}")
    if msg.image_index != 0:
        raise RequestError(422, "image_index must be 0 (the image is the current view, camera 0)")
    if msg.image_prompt is None:
        raise RequestError(422, "image_prompt is required (the backend needs the current RGB)")
    res = tuple(int(v) for v in msg.resolution)
    if res[1] % 32 or res[2] % 32:
        raise RequestError(422, f"resolution {list(res)}: H and W must be multiples of 32 "
                                "(FlashWorld: 16x VAE downsampling, 2x2 latent patches)")

    quats = np.array([c.quaternion for c in msg.cameras], float)
    norms = np.linalg.norm(quats, axis=1)
    if np.any(norms < 1e-6):
        raise RequestError(422, f"cameras[{int(np.argmin(norms))}].quaternion is zero")
    pos = np.array([c.position for c in msg.cameras], float)
    X = np.tile(np.eye(4), (n, 1, 1))
    X[:, :3, :3] = matrix_from_quat_wxyz(quats)
    X[:, :3, 3] = pos
    X0_inv = np.linalg.inv(X[0])
    X_rel = X0_inv[None] @ X  # FlashWorld: every camera relative to camera 0
    far = np.linalg.norm(X_rel[:, :3, 3], axis=1)
    if far.max() > limits.max_extent_m:
        raise RequestError(422, f"cameras[{int(far.argmax())}] is {far.max():.1f} from camera 0 "
                                f"(> {limits.max_extent_m}: wrong units or frame?)")
    intr = np.array([[c.fx, c.fy, c.cx, c.cy] for c in msg.cameras], float)
    fx, fy, cx, cy = intr[0]
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    if msg.intrinsics is not None:
        Ki = np.array(msg.intrinsics, float)
        if (np.abs(Ki[2] - [0, 0, 1]).max() > 1e-9 or abs(Ki[1, 0]) > 1e-9
                or np.abs(Ki[[0, 1, 0, 1], [0, 1, 2, 2]] - [fx, fy, cx, cy]).max() > 1e-6 * max(1.0, fx, fy)):
            raise RequestError(422, "intrinsics disagree with cameras[0] fx, fy, cx, cy")
        K = Ki

    rgb = _decode_image(msg.image_prompt, limits)
    h, w = rgb.shape[:2]
    if msg.depth is not None:
        if tuple(msg.depth.shape) != (h, w):
            raise RequestError(422, f"depth.shape {list(msg.depth.shape)} does not match the image ({h}, {w})")
        depth = _decode_array(msg.depth, "depth", ("f32", "png16"), limits)
        if depth.dtype == np.uint16:
            depth = depth.astype(np.float32) * np.float32(msg.depth.scale)
        depth = np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)  # DESIGN §4: non-finite = invalid
        if np.any(depth < 0):
            raise RequestError(422, "depth has negative values (metres, 0 = invalid)")
    elif limits.require_depth:
        raise RequestError(422, "depth is required by this backend")
    else:
        depth = np.zeros((h, w), np.float32)
    labels = None
    if msg.labels is not None:
        if tuple(msg.labels.shape) != (h, w):
            raise RequestError(422, f"labels.shape {list(msg.labels.shape)} does not match the image ({h}, {w})")
        labels = _decode_array(msg.labels, "labels", ("i32", "png16"), limits).astype(np.int32)
    if msg.X_WC is not None:
        X_WC = np.array(msg.X_WC, float)
        R = X_WC[:3, :3]
        if (np.abs(X_WC[3] - [0, 0, 0, 1]).max() > 1e-6 or np.abs(R.T @ R - np.eye(3)).max() > 1e-3
                or np.linalg.det(R) < 0):
            raise RequestError(422, "X_WC is not a rigid transform")
    elif limits.require_pose:
        raise RequestError(422, "X_WC (camera 0 in the world, Drake axes) is required by this backend")
    else:
        X_WC = np.eye(4)

    X_drake = pose_gl_to_drake(X_rel)
    X_drake[:, 3] = [0.0, 0.0, 0.0, 1.0]
    req = ImaginationRequest(rgb=rgb, depth=depth, labels=labels, K=K, X_WC=X_WC, kind=msg.kind,
                             X_WhatC=X_drake[1:], traj_id=msg.traj_id, seed=msg.seed,
                             text_prompt=msg.text_prompt)
    problems = [p for p in req.problems() if limits.require_depth or "depth has no valid" not in p]
    if problems:
        raise RequestError(422, "; ".join(problems))
    flashworld = {"image_prompt": msg.image_prompt, "text_prompt": msg.text_prompt, "resolution": list(res),
                  "image_index": msg.image_index,
                  "cameras": [{"position": list(c.position), "quaternion": list(c.quaternion), "fx": c.fx,
                               "fy": c.fy, "cx": c.cx, "cy": c.cy} for c in msg.cameras]}
    return DecodedRequest(request=req, resolution=res, cameras_gl=X_rel, intrinsics_px=intr,
                          has_depth=msg.depth is not None, has_pose=msg.X_WC is not None,
                          flashworld=flashworld)


# ---------------------------------------------------------------------------------- response


def gaussians_to_ply_bytes(g: Gaussians, comments: list[str] | None = None) -> bytes:
    """Gaussians in Ŵ (Drake axes) -> FlashWorld-layout PLY in Ŵ (OpenGL axes), with the project's
    extra properties ``label`` (int32) and ``confidence`` (float32)."""
    n = len(g)
    means = points_drake_to_gl(np.asarray(g.means, np.float64).reshape(n, 3))
    radii = np.maximum(np.asarray(g.radii, np.float64).reshape(n), 1e-6)
    cloud = SplatCloud.from_simple(means, np.asarray(g.colors, np.float64).reshape(n, 3), radii,
                                   np.asarray(g.opacities, np.float64).reshape(n))
    cloud.extras = {"label": np.asarray(g.labels, np.int32).reshape(n),
                    "confidence": np.asarray(g.confidences, np.float32).reshape(n)}
    return to_ply_bytes(cloud, flashworld_layout=True, comments=[PLY_FRAME_COMMENT] + list(comments or []))


def ply_bytes_to_gaussians(data: bytes, *, traj_id: int = 0, max_vertices: int = 20_000_000) -> tuple[Gaussians, dict]:
    """A 3DGS PLY in Ŵ (OpenGL axes; FlashWorld's 27-f_dc layout or standard 3DGS) -> imagined
    Gaussians in Ŵ (Drake axes). Raises PlyFormatError for bad data.

    radius = the largest axis scale (conservative), colour = SH DC, opacity = sigmoid(logit);
    ``label`` / ``confidence`` extras are used when present (FlashWorld has neither: label 0 =
    unknown, confidence = opacity)."""
    cloud = read_ply(data, nonfinite="drop", max_vertices=max_vertices)
    n = len(cloud)
    means = points_gl_to_drake(cloud.means.astype(np.float64))
    opac = cloud.opacities()
    labels = cloud.extras.get("label")
    labels = np.zeros(n, np.int32) if labels is None else np.asarray(labels).astype(np.int64)
    if labels.size and (labels.min() < np.iinfo(np.int32).min or labels.max() > np.iinfo(np.int32).max):
        raise PlyFormatError("label property out of int32 range")
    conf = cloud.extras.get("confidence")
    conf = opac if conf is None else np.asarray(conf, np.float64)
    conf = np.clip(np.where(np.isfinite(conf), conf, 0.0), 0.0, 1.0)
    try:
        g = make_gaussians(means, colors=cloud.colors_rgb(), radii=cloud.radii(), opacities=opac,
                           labels=labels.astype(np.int32), confidences=conf, source=SOURCE_IMG,
                           traj_id=int(traj_id))
    except ValueError as e:
        raise PlyFormatError(f"PLY values do not make valid Gaussians: {e}") from None
    info = {"n_dropped_nonfinite": int(cloud.info.get("n_dropped_nonfinite", 0)),
            "ply_comments": list(cloud.info.get("comments", []))[:8],
            "has_labels": "label" in cloud.extras, "has_confidence": "confidence" in cloud.extras}
    return g, info
