"""Tests of the `remote` world-model backend: FlashWorld's request format, the frame conversions at
that boundary, the FastAPI service (in-process, 127.0.0.1, ephemeral port) and its client.

No timed assertions (DESIGN §9): speeds are measured by ``remote.bench_remote``."""

import base64
import json
import math
import threading

import numpy as np
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("uvicorn")
httpx = pytest.importorskip("httpx")

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from systems.gaussians import SOURCE_IMG, make_gaussians  # noqa: E402
from systems.imagination.world_models import flashworld_format as fw  # noqa: E402
from systems.imagination.world_models.base import ImaginationRequest, ImaginedScene, WorldModel, WorldModelError  # noqa: E402
from systems.imagination.world_models.ply_io import C0, SplatCloud  # noqa: E402
from systems.imagination.world_models.remote import (RemoteConfig, RemoteWorldModel, ServerThread,  # noqa: E402
                                                     ServiceConfig, create_app, load_test)

F = np.diag([1.0, -1.0, -1.0])


# ------------------------------------------------------------------------------ helpers


def _rot(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def _random_poses(rng, n):
    X = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        q = rng.normal(size=4)
        X[i, :3, :3] = fw.matrix_from_quat_wxyz(q)
        X[i, :3, 3] = rng.uniform(-3, 3, 3)
    return X


def synthetic_request(h=48, w=64, n=5, traj_id=2, seed=7) -> ImaginationRequest:
    rng = np.random.default_rng(seed)
    f = (w / 2) / math.tan(math.radians(34.5))
    K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
    depth = np.full((h, w), 2.0, np.float32) + rng.uniform(0, 0.5, (h, w)).astype(np.float32)
    depth[0, 0] = 0.0
    depth[1, 1] = np.nan  # non-finite = invalid (DESIGN §4)
    X_WC = np.eye(4)
    X_WC[:3, :3] = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)  # Drake camera looking along +x_W
    X_WC[:3, 3] = [1.0, 2.0, 0.45]
    poses = np.tile(np.eye(4), (n, 1, 1))
    for k in range(n):
        poses[k, :3, :3] = _rot([0, 1, 0], -0.1 * (k + 1))  # yaw (about camera y = down)
        poses[k, :3, 3] = [-0.2 * (k + 1), 0.0, 0.1 * k]  # left and forward
    return ImaginationRequest(rgb=rng.integers(0, 256, (h, w, 3), dtype=np.uint8), depth=depth,
                              labels=rng.integers(0, 20, (h, w)).astype(np.int32), K=K, X_WC=X_WC,
                              kind="L", X_WhatC=poses, traj_id=traj_id, seed=3, text_prompt="find the cat")


def flashworld_ply_bytes(means, sh, opacity_logit, log_scales, quats) -> bytes:
    """A PLY laid out like FlashWorld's ``export_ply_for_gaussians`` (written here independently of
    ply_io): x y z, f_dc_0..26 (sh (N, 9, 3) flattened: coefficient-major, channel-minor), opacity,
    scale_0..2, rot_0..3 (w x y z); binary little endian, no normals."""
    n = len(means)
    names = ["x", "y", "z"] + [f"f_dc_{i}" for i in range(27)] + ["opacity", "scale_0", "scale_1",
                                                                 "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    header = ("ply\nformat binary_little_endian 1.0\n" + f"element vertex {n}\n"
              + "".join(f"property float {nm}\n" for nm in names) + "end_header\n").encode("ascii")
    cols = np.concatenate([means, sh.reshape(n, 27), opacity_logit[:, None], log_scales, quats], axis=1)
    return header + cols.astype("<f4").tobytes()


class EchoBackend:
    """Stub (not a world model): returns fixed Gaussians in Ŵ (Drake axes)."""

    name = "echo stub"
    is_oracle = False
    needs_world_pose = True

    def __init__(self, g=None):
        self.g = g if g is not None else make_gaussians(np.array([[0.0, 0.0, 2.0], [0.5, -0.2, 3.0]]),
                                                         colors=[[1, 0, 0], [0, 0.5, 1]], radii=[0.05, 0.1],
                                                         opacities=[0.9, 0.4], labels=[3, 7],
                                                         confidences=[0.8, 0.3], source=SOURCE_IMG)
        self.calls = 0
        self.last = None

    def imagine(self, request):
        self.calls += 1
        self.last = request
        return ImaginedScene(gaussians=self.g, backend=self.name, is_oracle=False, wall_time_s=0.001)


class FlashWorldPlyStub:
    """Stub of a FlashWorld adapter: answers a FlashWorld-layout PLY in camera 0's OpenGL frame."""

    name = "flashworld-format stub"
    is_oracle = False
    needs_depth = False
    needs_world_pose = False

    def __init__(self, ply: bytes):
        self.ply = ply
        self.last = None

    def imagine_ply(self, decoded):
        self.last = decoded
        return self.ply


class RaisingBackend:
    name = "raising stub"
    is_oracle = False

    def __init__(self):
        self.calls = 0

    def imagine(self, request):
        self.calls += 1
        raise RuntimeError("simulated GPU out of memory")


class HangingBackend:
    name = "hanging stub"
    is_oracle = False

    def __init__(self):
        self.release = threading.Event()
        self.started = threading.Event()

    def imagine(self, request):
        self.started.set()
        self.release.wait(timeout=20.0)  # bounded: the test sets it
        return ImaginedScene(gaussians=make_gaussians(np.zeros((1, 3)) + [0, 0, 1], source=SOURCE_IMG),
                             backend=self.name, is_oracle=False, wall_time_s=0.0)


def _post(url, body, headers=None, timeout=10.0):
    h = {"Content-Type": "application/json"}
    h.update(headers or {})
    with httpx.Client(trust_env=False, timeout=timeout) as c:
        return c.post(url + "/imagine", content=body, headers=h)


@pytest.fixture(scope="module")
def echo_server():
    backend = EchoBackend()
    with ServerThread(create_app(backend, ServiceConfig(max_request_bytes=1 << 20, max_cameras=16))) as srv:
        srv.backend = backend
        yield srv


@pytest.fixture(scope="module")
def valid_body():
    return fw.encode_request_bytes(synthetic_request())


# ------------------------------------------------------------------------------ frames


def test_pose_round_trip_and_camera0_is_identity():
    rng = np.random.default_rng(0)
    X = _random_poses(rng, 20)
    np.testing.assert_allclose(fw.pose_gl_to_drake(fw.pose_drake_to_gl(X)), X, atol=1e-12)
    np.testing.assert_allclose(fw.pose_drake_to_gl(np.eye(4)), np.eye(4))
    # Rotations stay proper rotations.
    R = fw.pose_drake_to_gl(X)[:, :3, :3]
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)


def test_camera_axes_conversion_matches_the_brief_and_the_geometry():
    rng = np.random.default_rng(1)
    X = _random_poses(rng, 10)
    for X_D in X:
        # R_GL = R_Drake · diag(1, -1, -1) for the same world frame.
        np.testing.assert_allclose(fw.camera_axes_drake_to_gl(X_D[:3, :3]), X_D[:3, :3] @ F)
        np.testing.assert_allclose(fw.camera_axes_gl_to_drake(fw.camera_axes_drake_to_gl(X_D[:3, :3])),
                                   X_D[:3, :3], atol=1e-12)
        # A point 1.5 m in front of the camera and 0.2 m below its centre: Drake (0, 0.2, 1.5)
        # in the camera frame, OpenGL (0, -0.2, -1.5). Both poses must map it to the same place
        # (expressed in Ŵ Drake resp. Ŵ OpenGL).
        p_W_drake = X_D[:3, :3] @ [0.0, 0.2, 1.5] + X_D[:3, 3]
        X_G = fw.pose_drake_to_gl(X_D)
        p_W_gl = X_G[:3, :3] @ [0.0, -0.2, -1.5] + X_G[:3, 3]
        np.testing.assert_allclose(fw.points_gl_to_drake(p_W_gl[None])[0], p_W_drake, atol=1e-12)


def test_flashworld_forward_motion_is_drake_forward():
    # FlashWorld's own example (examples/minimal/README.md, demo_trajectory.json): identity
    # quaternion [1, 0, 0, 0] and position [0, 0, -0.5] is a step *forward*.
    X_G = np.eye(4)
    X_G[2, 3] = -0.5
    X_D = fw.pose_gl_to_drake(X_G)
    np.testing.assert_allclose(X_D[:3, 3], [0, 0, 0.5])
    np.testing.assert_allclose(X_D[:3, :3], np.eye(3))


def test_quaternions_are_real_first_and_round_trip():
    q = fw.quat_wxyz_from_matrix(_rot([0, 0, 1], math.pi / 2))
    np.testing.assert_allclose(q, [math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)], atol=1e-12)
    np.testing.assert_allclose(fw.matrix_from_quat_wxyz(q) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    rng = np.random.default_rng(2)
    R = np.stack([fw.matrix_from_quat_wxyz(rng.normal(size=4)) for _ in range(200)]
                 + [_rot(rng.normal(size=3), math.pi) for _ in range(20)])  # incl. 180° (w = 0)
    q = fw.quat_wxyz_from_matrix(R)
    assert np.all(q[:, 0] >= 0)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(fw.matrix_from_quat_wxyz(q), R, atol=1e-9)


def _sh_basis(d):
    """The 3DGS real SH basis polynomials (degree <= 3, constants dropped) at unit directions d."""
    x, y, z = d.T
    xx, yy, zz = x * x, y * y, z * z
    return np.stack([np.ones_like(x), y, z, x, x * y, y * z, 2 * zz - xx - yy, x * z, xx - yy,
                     y * (3 * xx - yy), x * y * z, y * (4 * zz - xx - yy), z * (2 * zz - 3 * xx - 3 * yy),
                     x * (4 * zz - xx - yy), z * (xx - yy), x * (xx - 3 * yy)], axis=1)


def test_splat_cloud_gl_to_drake_preserves_geometry_and_view_dependent_colour():
    rng = np.random.default_rng(3)
    n = 50
    cloud = SplatCloud(means=rng.normal(size=(n, 3)), sh_dc=rng.normal(size=(n, 3)),
                       opacity_logit=rng.normal(size=n), log_scales=rng.normal(-3, 1, (n, 3)),
                       quats_wxyz=rng.normal(size=(n, 4)), sh_rest=rng.normal(size=(n, 15, 3)))
    out = fw.splat_cloud_gl_to_drake(cloud)
    np.testing.assert_allclose(out.means, cloud.means * [1, -1, -1], rtol=1e-6)
    R_gl = fw.matrix_from_quat_wxyz(cloud.quats_wxyz.astype(float))
    R_d = fw.matrix_from_quat_wxyz(out.quats_wxyz.astype(float))
    np.testing.assert_allclose(R_d, F @ R_gl @ F, atol=1e-6)
    d_gl = rng.normal(size=(30, 3))
    d_gl /= np.linalg.norm(d_gl, axis=1, keepdims=True)
    d_d = d_gl @ F  # the same directions in Drake axes
    sh_gl = np.concatenate([cloud.sh_dc[:, None], cloud.sh_rest], axis=1).astype(float)
    sh_d = np.concatenate([out.sh_dc[:, None], out.sh_rest], axis=1).astype(float)
    col_gl = np.einsum("mk,nkc->nmc", _sh_basis(d_gl), sh_gl)
    col_d = np.einsum("mk,nkc->nmc", _sh_basis(d_d), sh_d)
    np.testing.assert_allclose(col_d, col_gl, atol=1e-5)


# ------------------------------------------------------------------------------ schema


def test_request_encode_decode_round_trip():
    req = synthetic_request()
    body = fw.encode_request(req)
    # FlashWorld's fields, names and shapes.
    assert body["image_prompt"].startswith("data:image/png;base64,")
    assert body["resolution"] == [24, 480, 704] and body["image_index"] == 0
    cams = body["cameras"]
    assert len(cams) == 1 + len(req.X_WhatC)
    assert set(cams[0]) == {"position", "quaternion", "fx", "fy", "cx", "cy"}
    assert cams[0]["position"] == [0.0, 0.0, 0.0] and cams[0]["quaternion"] == [1.0, 0.0, 0.0, 0.0]
    assert cams[1]["fx"] == pytest.approx(req.K[0, 0]) and cams[1]["cx"] == pytest.approx(req.K[0, 2])
    assert body["depth"]["encoding"] == "png16" and body["labels"]["encoding"] == "png16"  # defaults
    assert json.loads(fw.encode_request_bytes(req)) == body
    dec = fw.decode_request(fw.encode_request_bytes(req, depth_encoding="f32"))  # bit-exact depth
    r = dec.request
    np.testing.assert_allclose(r.X_WhatC, req.X_WhatC, atol=1e-12)
    np.testing.assert_array_equal(r.rgb, req.rgb)
    np.testing.assert_array_equal(r.depth, np.where(np.isfinite(req.depth), req.depth, 0))
    np.testing.assert_array_equal(r.labels, req.labels)
    np.testing.assert_allclose(r.K, req.K)
    np.testing.assert_allclose(r.X_WC, req.X_WC)
    assert (r.kind, r.traj_id, r.seed, r.text_prompt) == ("L", 2, 3, "find the cat")
    np.testing.assert_allclose(dec.cameras_gl[0], np.eye(4), atol=1e-12)
    # Lossy encodings stay close (JPEG on a smooth image; noise is JPEG's worst case).
    yy, xx = np.mgrid[0:req.rgb.shape[0], 0:req.rgb.shape[1]]
    req.rgb = np.stack([xx * 3, yy * 4, xx + yy], axis=-1).astype(np.uint8)
    dec = fw.decode_request(fw.encode_request_bytes(req, image_format="jpeg", depth_encoding="png16"))
    valid = np.isfinite(req.depth) & (req.depth > 0)
    assert np.abs(dec.request.depth[valid] - req.depth[valid]).max() <= 0.0005 + 1e-6
    assert np.abs(dec.request.rgb.astype(int) - req.rgb).mean() < 3


def test_decode_reexpresses_cameras_relative_to_camera0():
    # A FlashWorld client may send camera 0 anywhere; FlashWorld normalises to camera 0 and so do we.
    req = synthetic_request()
    body = fw.encode_request(req)
    X_off = np.eye(4)
    X_off[:3, :3] = _rot([0.3, 1, 0.2], 0.7)
    X_off[:3, 3] = [1.0, -2.0, 0.5]
    for c in body["cameras"]:
        X = np.eye(4)
        X[:3, :3] = fw.matrix_from_quat_wxyz(c["quaternion"])
        X[:3, 3] = c["position"]
        X = X_off @ X
        c["position"] = X[:3, 3].tolist()
        c["quaternion"] = fw.quat_wxyz_from_matrix(X[:3, :3]).tolist()
    dec = fw.decode_request(json.dumps(body).encode())
    np.testing.assert_allclose(dec.request.X_WhatC, req.X_WhatC, atol=1e-9)


# ------------------------------------------------------------------------------ service + client


@pytest.fixture(scope="module")
def layout_requests():
    pytest.importorskip("open3d")
    from systems.imagination.world_models.layout import demo_requests

    reqs = demo_requests(width=160, height=120)
    assert reqs, "the occluder sampler found no trajectory in the demo scenario"
    return reqs


def test_layout_round_trip_through_the_service_matches_local(layout_requests):
    from systems.imagination.world_models.layout import LayoutWorldModel

    local = LayoutWorldModel()
    with ServerThread(create_app(LayoutWorldModel())) as srv:
        with RemoteWorldModel(RemoteConfig(base_url=srv.base_url, depth_encoding="f32")) as dut:
            assert isinstance(dut, WorldModel)
            assert dut.name == "remote"
            for req in layout_requests:
                a = local.imagine(req)
                b = dut.imagine(req)
                assert b.backend == "remote: layout" and b.is_oracle is False
                assert b.info["server_backend"] == "layout" and b.info["attempts"] == 1
                ga, gb = a.gaussians, b.gaussians
                assert len(gb) == len(ga) > 0
                np.testing.assert_allclose(gb.means, ga.means, atol=1e-5)  # float32 PLY
                np.testing.assert_allclose(gb.colors, ga.colors, atol=1e-5)
                np.testing.assert_allclose(gb.radii, ga.radii, rtol=1e-5, atol=1e-6)
                np.testing.assert_allclose(gb.opacities, ga.opacities, atol=2e-6)
                np.testing.assert_array_equal(gb.labels, ga.labels)
                np.testing.assert_allclose(gb.confidences, ga.confidences, atol=1e-7)
                assert np.all(gb.source == SOURCE_IMG) and np.all(gb.traj_id == req.traj_id)


def test_flashworld_layout_ply_from_a_stub_backend_becomes_gaussians_in_What_drake():
    rng = np.random.default_rng(4)
    n = 40
    means_gl = rng.normal(size=(n, 3)) + [0, 0, -3]  # in front of camera 0 (OpenGL: -z)
    sh = rng.normal(scale=0.3, size=(n, 9, 3))
    logit = rng.normal(size=n)
    log_scales = rng.normal(-3, 0.5, (n, 3))
    quats = rng.normal(size=(n, 4))
    ply = flashworld_ply_bytes(means_gl, sh, logit, log_scales, quats)
    stub = FlashWorldPlyStub(ply)
    with ServerThread(create_app(stub)) as srv:
        with RemoteWorldModel(RemoteConfig(base_url=srv.base_url)) as dut:
            req = synthetic_request(traj_id=5)
            scene = dut.imagine(req)
    g = scene.gaussians
    assert scene.backend == "remote: flashworld-format stub"
    np.testing.assert_allclose(g.means, means_gl * [1, -1, -1], atol=1e-5)
    assert np.all(g.means[:, 2] > 0)  # in front of the camera in Drake axes
    np.testing.assert_allclose(g.colors, np.clip(0.5 + C0 * sh[:, 0, :], 0, 1), atol=1e-5)
    np.testing.assert_allclose(g.radii, np.exp(log_scales).max(axis=1), rtol=1e-5)
    np.testing.assert_allclose(g.opacities, 1 / (1 + np.exp(-logit)), atol=1e-5)
    np.testing.assert_allclose(g.confidences, g.opacities)  # FlashWorld has no confidence
    assert np.all(g.labels == 0) and np.all(g.traj_id == 5) and np.all(g.source == SOURCE_IMG)
    # The adapter saw FlashWorld's own camera list: camera 0 the identity, then the trajectory.
    dec = stub.last
    assert dec.resolution == (24, 480, 704) and len(dec.cameras_gl) == 1 + len(req.X_WhatC)
    np.testing.assert_allclose(dec.cameras_gl[1:], fw.pose_drake_to_gl(req.X_WhatC), atol=1e-9)
    sent = fw.encode_request(req)
    assert dec.flashworld == {k: sent[k] for k in ("image_prompt", "text_prompt", "resolution",
                                                   "image_index", "cameras")}
    assert not dec.has_depth or dec.request.depth.shape == req.depth.shape


def test_service_needs_neither_drake_nor_torch():
    import subprocess
    import sys
    from pathlib import Path

    # A FlashWorld GPU server runs the service from its own environment (no drake, its own torch).
    code = ("import sys; sys.modules['pydrake'] = None; sys.modules['torch'] = None; "
            "sys.modules['open3d'] = None; "
            "from systems.imagination.world_models.remote import create_app, RemoteWorldModel, RemoteConfig; "
            "from systems.imagination.world_models.base import NoImagination; "
            "create_app(NoImagination()); RemoteWorldModel(RemoteConfig()).close(); print('ok')")
    root = Path(__file__).resolve().parent.parent
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_health(echo_server):
    with RemoteWorldModel(RemoteConfig(base_url=echo_server.base_url)) as dut:
        doc = dut.health()
    assert doc["status"] == "ok" and doc["backend"] == "echo stub" and doc["is_oracle"] is False
    assert doc["version"] and doc["response_frame"] == "What_opengl"
    assert doc["max_request_bytes"] == 1 << 20


def test_oracle_flag_travels_with_the_answer():
    class OracleStub(EchoBackend):
        name = "oracle stub (simulation upper bound)"
        is_oracle = True

    with ServerThread(create_app(OracleStub())) as srv:
        with RemoteWorldModel(RemoteConfig(base_url=srv.base_url)) as dut:
            assert dut.is_oracle is False  # nothing reported yet
            scene = dut.imagine(synthetic_request())
            assert scene.is_oracle is True and dut.is_oracle is True
            assert "oracle" in scene.backend


def test_oversized_requests_get_413_and_the_server_keeps_serving(echo_server, valid_body):
    url = echo_server.base_url
    big = b'{"text_prompt":"' + b"x" * (2 << 20) + b'"}'  # 2 MiB > the 1 MiB limit
    assert _post(url, big).status_code == 413  # Content-Length checked before reading

    def chunks():  # no Content-Length: the streamed body is cut at the limit
        for _ in range(40):
            yield b"x" * 65536

    with httpx.Client(trust_env=False, timeout=10) as c:
        r = c.post(url + "/imagine", content=chunks(), headers={"Content-Type": "application/json"})
        assert r.status_code == 413
        assert c.get(url + "/health").status_code == 200
    assert _post(url, valid_body).status_code == 200


def _mutated(body: bytes, path, value) -> bytes:
    d = json.loads(body)
    node = d
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    return json.dumps(d).encode()


@pytest.mark.parametrize("case,status,needle", [
    ("not json", 400, "JSON"),
    ("json array", 400, "JSON"),
    ("position strings", 422, "cameras.1.position"),
    ("nan", 422, "finite"),
    ("fx bool", 422, "fx"),
    ("unknown field", 422, "extra"),
    ("not base64", 422, "base64"),
    ("undecodable png", 422, "undecodable"),
    ("gif", 422, "PNG nor JPEG"),
    ("too many cameras", 422, "exceed"),
    ("one camera", 422, "at least one"),
    ("depth bytes", 422, "bytes"),
    ("depth shape", 422, "does not match"),
    ("bad resolution", 422, "multiples of 32"),
    ("image_index", 422, "image_index"),
    ("zero quaternion", 422, "zero"),
    ("far camera", 422, "wrong units"),
    ("no X_WC", 422, "X_WC"),
    ("file path prompt", 422, "base64"),
    ("content type", 415, "Content-Type"),
])
def test_bad_requests_get_clear_4xx(echo_server, valid_body, case, status, needle):
    body, headers = valid_body, {}
    d = json.loads(valid_body)
    png_head = b"\x89PNG\r\n\x1a\n" + b"\x00\x00\x00\rIHDR" + b"\x00\x00\x00\x40\x00\x00\x00\x30" + b"junk" * 10
    if case == "not json":
        body = b"{not json"
    elif case == "json array":
        body = b"[1, 2, 3]"
    elif case == "position strings":
        body = _mutated(valid_body, ["cameras", 1, "position"], ["1", "2", "3"])
    elif case == "nan":
        body = _mutated(valid_body, ["cameras", 0, "fx"], float("nan"))  # json.dumps writes NaN
    elif case == "fx bool":
        body = _mutated(valid_body, ["cameras", 0, "fx"], True)
    elif case == "unknown field":
        body = _mutated(valid_body, ["cameraz"], [])
    elif case == "not base64":
        body = _mutated(valid_body, ["image_prompt"], "data:image/png;base64,@@@not*base64@@@")
    elif case == "undecodable png":
        body = _mutated(valid_body, ["image_prompt"], "data:image/png;base64," + base64.b64encode(png_head).decode())
    elif case == "gif":
        body = _mutated(valid_body, ["image_prompt"], base64.b64encode(b"GIF89a" + b"\x00" * 30).decode())
    elif case == "too many cameras":
        body = _mutated(valid_body, ["cameras"], d["cameras"] * 4)  # 24 > 16
    elif case == "one camera":
        body = _mutated(valid_body, ["cameras"], d["cameras"][:1])
    elif case == "depth bytes":
        body = _mutated(valid_body, ["depth"], {"encoding": "f32", "shape": [48, 64],
                                                "data": base64.b64encode(b"\x00" * 12).decode()})
    elif case == "depth shape":
        body = _mutated(valid_body, ["depth", "shape"], [10, 10])
    elif case == "bad resolution":
        body = _mutated(valid_body, ["resolution"], [24, 480, 700])
    elif case == "image_index":
        body = _mutated(valid_body, ["image_index"], 3)
    elif case == "zero quaternion":
        body = _mutated(valid_body, ["cameras", 2, "quaternion"], [0, 0, 0, 0])
    elif case == "far camera":
        body = _mutated(valid_body, ["cameras", 2, "position"], [0, 0, -500.0])
    elif case == "no X_WC":
        body = _mutated(valid_body, ["X_WC"], None)
    elif case == "file path prompt":
        body = _mutated(valid_body, ["image_prompt"], "/etc/passwd")
    elif case == "content type":
        headers = {"Content-Type": "text/plain"}
    r = _post(echo_server.base_url, body, headers)
    assert r.status_code == status, r.text
    assert needle.lower() in r.json()["detail"].lower(), r.text


def test_client_does_not_retry_4xx_and_reports_the_reason(echo_server):
    req = synthetic_request()
    req.X_WhatC = np.concatenate([req.X_WhatC] * 4)  # 21 cameras > max_cameras = 16
    calls = echo_server.backend.calls
    with RemoteWorldModel(RemoteConfig(base_url=echo_server.base_url, retries=3, backoff_s=0.01)) as dut:
        with pytest.raises(WorldModelError, match="HTTP 422.*exceed"):
            dut.imagine(req)
        doc = dut.health()
    assert echo_server.backend.calls == calls
    assert doc["counters"]["client_errors"] >= 1


_json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=20),
    lambda children: st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=8), children, max_size=5),
    max_leaves=12)
_paths = st.sampled_from([["image_prompt"], ["text_prompt"], ["resolution"], ["resolution", 1], ["image_index"],
                          ["cameras"], ["cameras", 0], ["cameras", 1, "position"], ["cameras", 1, "quaternion", 0],
                          ["cameras", 2, "fx"], ["depth"], ["depth", "shape"], ["depth", "encoding"],
                          ["depth", "data"], ["labels"], ["labels", "encoding"], ["intrinsics"], ["X_WC"],
                          ["X_WC", 3], ["seed"], ["kind"], ["traj_id"], ["new_key"]])


@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(path=_paths, value=_json_values)
def test_fuzzed_fields_never_give_500(echo_server, valid_body, path, value):
    body = json.dumps(_mutate_any(json.loads(valid_body), path, value)).encode()
    r = _post(echo_server.base_url, body)
    assert r.status_code in (200, 400, 413, 422), r.text
    if r.status_code != 200:
        assert r.json()["detail"]


def _mutate_any(d, path, value):
    node = d
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value
    return d


@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=600) | st.text(max_size=300).map(str.encode))
def test_fuzzed_bodies_never_give_500(echo_server, data):
    r = _post(echo_server.base_url, data)
    assert 400 <= r.status_code < 500, r.text


def test_server_keeps_serving_after_fuzzing(echo_server, valid_body):
    assert _post(echo_server.base_url, valid_body).status_code == 200
    with RemoteWorldModel(RemoteConfig(base_url=echo_server.base_url)) as dut:
        assert dut.health()["status"] == "ok"


def test_authentication(tmp_path):
    token_file = tmp_path / "token"
    token_file.write_text("s3cret-token\n")
    bad_file = tmp_path / "bad"
    bad_file.write_text("wrong\n")
    backend = EchoBackend()
    with ServerThread(create_app(backend, ServiceConfig(token="s3cret-token"))) as srv:
        body = fw.encode_request_bytes(synthetic_request())
        r = _post(srv.base_url, body)
        assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
        assert _post(srv.base_url, body, {"Authorization": "Bearer wrong"}).status_code == 403
        assert _post(srv.base_url, body, {"Authorization": "Basic s3cret-token"}).status_code == 403
        with httpx.Client(trust_env=False) as c:
            assert c.get(srv.base_url + "/health").status_code == 401
        assert backend.calls == 0
        with RemoteWorldModel(RemoteConfig(base_url=srv.base_url, token_file=str(token_file))) as dut:
            assert len(dut.imagine(synthetic_request()).gaussians) == 2
        with RemoteWorldModel(RemoteConfig(base_url=srv.base_url, token_file=str(bad_file), retries=2)) as dut:
            with pytest.raises(WorldModelError, match="HTTP 403"):
                dut.imagine(synthetic_request())
    with pytest.raises(ValueError, match="token file"):
        RemoteWorldModel(RemoteConfig(token_file=str(tmp_path / "missing")))


def test_backend_exception_gives_500_and_bounded_client_retries():
    backend = RaisingBackend()
    with ServerThread(create_app(backend)) as srv:
        r = _post(srv.base_url, fw.encode_request_bytes(synthetic_request()))
        assert r.status_code == 500 and "simulated GPU out of memory" in r.json()["detail"]
        with RemoteWorldModel(RemoteConfig(base_url=srv.base_url, retries=2, backoff_s=0.01)) as dut:
            with pytest.raises(WorldModelError, match=r"3 attempt\(s\).*HTTP 500.*out of memory"):
                dut.imagine(synthetic_request())
            assert dut.health()["counters"]["backend_errors"] == 4
    assert backend.calls == 4


def test_unreachable_service_is_a_world_model_error():
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens there now
    with RemoteWorldModel(RemoteConfig(base_url=f"http://127.0.0.1:{port}", retries=1, backoff_s=0.01)) as dut:
        with pytest.raises(WorldModelError, match=r"2 attempt\(s\).*connection error"):
            dut.imagine(synthetic_request())


def test_hanging_backend_hits_the_client_deadline():
    backend = HangingBackend()
    try:
        with ServerThread(create_app(backend)) as srv:
            with RemoteWorldModel(RemoteConfig(base_url=srv.base_url, timeout_s=0.5, retries=3,
                                               backoff_s=0.05)) as dut:
                with pytest.raises(WorldModelError, match="deadline"):
                    dut.imagine(synthetic_request())
            assert backend.started.is_set()
            backend.release.set()
    finally:
        backend.release.set()


def test_backend_timeout_504_then_busy_503_then_recovery():
    backend = HangingBackend()
    cfg = ServiceConfig(backend_timeout_s=0.3, queue_timeout_s=0.2, max_concurrency=1, max_queue=1)
    body = fw.encode_request_bytes(synthetic_request())
    try:
        with ServerThread(create_app(backend, cfg)) as srv:
            r = _post(srv.base_url, body)
            assert r.status_code == 504 and "did not answer" in r.json()["detail"]
            # The hung call still holds the only slot: the next request waits, then gets 503.
            r = _post(srv.base_url, body)
            assert r.status_code == 503 and r.headers.get("retry-after") == "1"
            backend.release.set()  # the backend returns; its slot frees
            for _ in range(50):  # bounded
                r = _post(srv.base_url, body)
                if r.status_code == 200:
                    break
            assert r.status_code == 200
    finally:
        backend.release.set()


def test_full_queue_answers_503_immediately():
    backend = HangingBackend()
    cfg = ServiceConfig(max_concurrency=1, max_queue=0, backend_timeout_s=10.0)
    body = fw.encode_request_bytes(synthetic_request())
    try:
        with ServerThread(create_app(backend, cfg)) as srv:
            t = threading.Thread(target=lambda: _post(srv.base_url, body, timeout=15.0), daemon=True)
            t.start()
            assert backend.started.wait(timeout=10.0)
            r = _post(srv.base_url, body)
            assert r.status_code == 503 and "queue full" in r.json()["detail"]
            backend.release.set()
            t.join(timeout=15.0)
    finally:
        backend.release.set()


def test_response_size_cap_and_garbage_ply_are_world_model_errors():
    with ServerThread(create_app(FlashWorldPlyStub(b"ply\nformat binary_little_endian 1.0\nelement vertex 5\n"))) as srv:
        with RemoteWorldModel(RemoteConfig(base_url=srv.base_url)) as dut:
            with pytest.raises(WorldModelError, match="unreadable PLY"):
                dut.imagine(synthetic_request())
    n = 1000
    ply = flashworld_ply_bytes(np.zeros((n, 3)), np.zeros((n, 9, 3)), np.zeros(n), np.zeros((n, 3)),
                               np.tile([1.0, 0, 0, 0], (n, 1)))
    with ServerThread(create_app(FlashWorldPlyStub(ply))) as srv:
        with RemoteWorldModel(RemoteConfig(base_url=srv.base_url, max_response_bytes=10_000)) as dut:
            with pytest.raises(WorldModelError, match="max_response_bytes"):
                dut.imagine(synthetic_request())


def test_client_rejects_bad_requests_and_configs_before_sending():
    with RemoteWorldModel(RemoteConfig(base_url="http://127.0.0.1:9")) as dut:
        req = synthetic_request()
        req.depth = np.zeros((3, 3), np.float32)
        with pytest.raises(WorldModelError, match="bad request"):
            dut.imagine(req)
    with pytest.raises(ValueError, match="base_url"):
        RemoteWorldModel(RemoteConfig(base_url="file:///etc/passwd"))
    with pytest.raises(ValueError, match="retries"):
        RemoteWorldModel(RemoteConfig(retries=1000))
    with RemoteWorldModel(RemoteConfig(base_url="http://127.0.0.1:9", max_request_bytes=1000)) as dut:
        with pytest.raises(WorldModelError, match="max_request_bytes"):
            dut.imagine(synthetic_request())


def test_remote_config_loads_from_yaml():
    from pydrake.common.yaml import yaml_load_typed

    cfg = yaml_load_typed(schema=RemoteConfig, data="base_url: http://127.0.0.1:9000\nretries: 1\n"
                                                    "resolution: [16, 480, 704]\ntoken_file: /tmp/t\n")
    assert cfg.base_url == "http://127.0.0.1:9000" and cfg.retries == 1 and cfg.resolution == [16, 480, 704]
    assert cfg.token_file == "/tmp/t"


def test_load_with_four_concurrent_clients_has_no_failures(echo_server):
    reqs = [synthetic_request(traj_id=i) for i in range(3)]
    res = load_test(echo_server.base_url, reqs, clients=4, duration_s=3.0)
    assert res["failed"] == 0, res["errors"]
    assert res["ok"] > 0


@pytest.mark.slow
def test_bench_remote_runs_short(layout_requests):
    from systems.imagination.world_models.remote import bench_remote

    rows = bench_remote(repeats=1, load_duration_s=3.0, clients=4, width=160, height=120)
    assert all({"name", "median_s", "p90_s", "notes"} <= set(r) for r in rows)
    load = [r for r in rows if r["name"].startswith("load:")]
    assert load and load[0]["failed"] == 0, load


def _serve_script():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "scripts" / "serve_world_model.py"
    spec = importlib.util.spec_from_file_location("serve_world_model", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_serve_script_refuses_unsafe_or_incomplete_setups(tmp_path, capsys):
    mod = _serve_script()
    assert mod.main(["--backend", "layout", "--host", "0.0.0.0"]) == 2
    assert "without --token-file" in capsys.readouterr().err
    assert mod.main(["--backend", "oracle"]) == 2
    assert "--scenario" in capsys.readouterr().err
    assert mod.main(["--backend", "layout", "--token-file", str(tmp_path / "missing")]) == 2
    assert mod._is_loopback("127.0.0.1") and mod._is_loopback("::1") and not mod._is_loopback("0.0.0.0")
