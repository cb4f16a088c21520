"""Segmenters for the robot (issue 18 items 1-4): open-vocabulary labels -> categories, instance
masks / boxes -> a label image aligned with depth, the remote segmenter service (4xx paths, token,
limits) and its client, the TorchScript loader, and the asynchronous stage in the hardware
station (a slow segmenter never blocks the loop; deterministic: fake executor, Drake time)."""

import json

import numpy as np
import pytest

from scenes import categories
from systems.perception.async_segmentation import (AsyncSegmentationConfig, SegmentationState,
                                                   segmentation_step)
from systems.perception.instances import (RasterizeConfig, SegmentInstance, labels_to_instances, mask_from_json,
                                          mask_to_json, rasterize_instances, rle_decode, rle_encode,
                                          rle_from_string, rle_to_string)
from systems.perception.label_vocabulary import LabelMapper, LabelMapperConfig, default_mapper
from systems.perception.segmentation import GroundTruthSegmenter, NoisySegmenter, SegmentationResult
from systems.types import RgbdFrame

# ------------------------------------------------------------------------------ label mapping

PHRASES = [  # (free-text label, expected category) -- "unknown" must never become a category
    ("armchair", "chair"), ("office chair", "chair"), ("a red office chair", "chair"), ("Chairs", "chair"),
    ("potted plant", "plant"), ("potted_plant", "plant"), ("houseplant", "plant"), ("flower pot on a table", "plant"),
    ("vase of flowers", "plant"),
    ("waste bin", "trash_can"), ("trashcans", "trash_can"), ("garbage can", "trash_can"), ("wastebasket", "trash_can"),
    ("couch", "sofa"), ("loveseat", "sofa"), ("sofas", "sofa"),
    ("tv", "tv_monitor"), ("TV-monitor", "tv_monitor"), ("computer monitor", "tv_monitor"), ("television", "tv_monitor"),
    ("kitten", "cat"), ("tabby cat", "cat"), ("bunk bed", "bed"), ("sofa bed", "bed"), ("toilets", "toilet"),
    ("rucksack", "backpack"), ("school bag", "backpack"),
    ("wooden coffee table", "table"), ("writing desk", "desk"), ("chest of drawers", "cabinet"), ("cupboard", "cabinet"),
    ("bookshelves", "shelf"), ("room divider", "divider"), ("closet", "wardrobe"), ("washbasin", "sink"),
    ("countertop", "counter"), ("bedside table", "nightstand"), ("night-stand", "nightstand"), ("fridge", "refrigerator"),
    ("refridgerator", "refrigerator"), ("bath tub", "bathtub"), ("wall", "wall"), ("carpet", "floor"), ("doorway", "door"),
    # must map to unknown: other things, parts, look-alikes, depictions, nonsense
    ("sofa cushion", "unknown"), ("throw pillow", "unknown"), ("tv remote", "unknown"), ("cat bed", "unknown"),
    ("cat tree", "unknown"), ("toy cat", "unknown"), ("stuffed cat", "unknown"), ("picture of a cat", "unknown"),
    ("cat statue", "unknown"), ("dog", "unknown"), ("lamp", "unknown"), ("table lamp", "unknown"), ("handbag", "unknown"),
    ("bag", "unknown"), ("vase", "unknown"), ("laptop", "unknown"), ("ceiling", "unknown"), ("window", "unknown"),
    ("kitchen", "unknown"), ("person sitting on a chair", "unknown"), ("stool", "unknown"), ("bench", "unknown"),
    ("car", "unknown"), ("xyzzy", "unknown"), ("", "unknown"), ("???", "unknown"), ("furniture", "unknown"),
    ("televison", "unknown"),  # a misspelling too far from any phrase: unknown, not a guess
]


@pytest.mark.parametrize("phrase,expected", PHRASES)
def test_label_mapping_table(phrase, expected):
    m = default_mapper()(phrase)
    assert m.category == expected, (phrase, m)
    assert m.category_id == (0 if expected == "unknown" else categories.id_of(expected))
    assert (m.score >= 0.8) if expected != "unknown" else m.score == 0.0


def test_label_mapping_threshold_and_extra_phrases():
    strict = LabelMapper(LabelMapperConfig(min_similarity=0.95))
    assert strict("refridgerator").category == "unknown"  # fuzzy 0.82 < 0.95
    assert strict("a red office chair").category == "unknown"  # head match 0.9 < 0.95
    assert strict("armchair").category == "chair"  # exact 1.0
    extra = LabelMapper(LabelMapperConfig(extra_phrases={"sofa": ["davenport"]}))
    assert extra("davenport").category == "sofa" and default_mapper()("davenport").category == "unknown"


def test_label_mapping_optional_embedding_hook():
    # A toy "embedding" (bag of letters) only to exercise the hook: phrases the lexical steps
    # leave unknown are compared with the table's phrases; the threshold and margin still apply.
    def embed(texts):
        out = np.zeros((len(texts), 26))
        for i, t in enumerate(texts):
            for ch in t:
                if "a" <= ch <= "z":
                    out[i, ord(ch) - 97] += 1
        return out + 1e-9

    mapper = LabelMapper(LabelMapperConfig(min_embedding_cosine=0.99), embed=embed)
    assert mapper("hcira").category == "chair" and mapper("hcira").how == "embedding"  # an anagram of "chair"
    assert mapper("zzzz").category == "unknown"


# ------------------------------------------------------------------------------ instances


def test_rle_and_png_masks_round_trip():
    rng = np.random.default_rng(0)
    for _ in range(30):
        h, w = (int(v) for v in rng.integers(1, 30, 2))
        m = rng.random((h, w)) < rng.random()
        counts = rle_encode(m)
        assert (rle_decode(counts, h, w) == m).all()
        assert rle_from_string(rle_to_string(counts), h * w + 1) == counts
        for fmt in ("rle", "png"):
            assert (mask_from_json(mask_to_json(m, fmt)) == m).all()
        assert (mask_from_json({"size": [h, w], "counts": counts}) == m).all()  # uncompressed form


def test_malformed_masks_are_request_errors():
    from systems.image_codec import RequestError

    for bad in ({"size": [2, 2], "counts": [1, 1]}, {"size": [2, 2], "counts": "!!"}, {"size": [0, 2], "counts": []},
                {"png": "not base64!"}, {"size": [2, 2], "counts": [True, 3]}, [1, 2], {"png": 3}):
        with pytest.raises(RequestError):
            mask_from_json(bad)


def _scene(h=60, w=80):
    """Depth: a wall at 4 m, a box-shaped object at 1.5 m in rows 20-39, columns 30-49."""
    depth = np.full((h, w), 4.0, np.float32)
    depth[20:40, 30:50] = 1.5
    depth[0, :] = 0.0  # invalid row
    return depth


def test_fake_instances_become_a_label_image_aligned_with_depth():
    depth = _scene()
    h, w = depth.shape
    sofa = np.zeros((h, w), bool)
    sofa[40:55, 5:25] = True
    plant_half = np.zeros((h // 2, w // 2), bool)  # a mask at half the resolution: resized to depth
    plant_half[2:6, 60 // 2 + 5:60 // 2 + 9] = True
    low = np.ones((h, w), bool)
    instances = [
        SegmentInstance(label="couch", score=0.9, mask=sofa),
        SegmentInstance(label="potted plant", score=0.8, mask=plant_half),
        SegmentInstance(label="armchair", score=0.7, box=(28.0, 18.0, 52.0, 42.0)),  # box around the near object
        SegmentInstance(label="sofa cushion", score=0.95, mask=sofa),  # unknown phrase: paints nothing
        SegmentInstance(label="bed", score=0.1, mask=low),  # below min_score
    ]
    res, info = rasterize_instances(instances, depth, (h, w), default_mapper(), RasterizeConfig(min_score=0.3))
    assert res.labels.shape == depth.shape and res.confidence.shape == depth.shape
    assert (res.labels[sofa] == categories.id_of("sofa")).all()
    assert (res.labels[4:12, 70:78] == categories.id_of("plant")).all()
    # the box labels the near object only, not the wall behind it inside the box
    assert (res.labels[20:40, 30:50] == categories.id_of("chair")).all()
    assert (res.labels[18:20, 28:52] == 0).all() and (res.labels[40:42, 30:50] == 0).all()
    assert np.isclose(res.confidence[25, 35], 0.7)
    assert info["unknown_label"] == 1 and info["low_score"] == 1 and info["painted"] == 3
    assert (res.labels == categories.id_of("bed")).sum() == 0


def test_higher_score_wins_where_instances_overlap():
    depth = np.ones((10, 10), np.float32)
    a = np.zeros((10, 10), bool)
    a[:, :6] = True
    b = np.zeros((10, 10), bool)
    b[:, 4:] = True
    res, _ = rasterize_instances([SegmentInstance(label="chair", score=0.9, mask=a),
                                  SegmentInstance(label="sofa", score=0.5, mask=b)], depth, (10, 10), default_mapper())
    assert (res.labels[:, 4:6] == categories.id_of("chair")).all() and (res.labels[:, 6:] == categories.id_of("sofa")).all()


# ------------------------------------------------------------------------------ remote service

fastapi = pytest.importorskip("fastapi")
httpx = pytest.importorskip("httpx")

from systems.perception.remote_segmenter import (RemoteSegmenter, RemoteSegmenterConfig,  # noqa: E402
                                                 SegmenterError, SegmenterServiceConfig, SimulatedInstanceBackend,
                                                 create_app, encode_request)
from systems.remote_http import ServerThread  # noqa: E402


def _frame(h=60, w=80, t=1.0, with_labels=True):
    depth = _scene(h, w)
    labels = np.full((h, w), categories.id_of("wall"), np.int32)
    labels[20:40, 30:50] = categories.id_of("sofa")
    labels[45:58, 60:75] = categories.id_of("cat")
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[..., 0] = (labels * 7 % 255).astype(np.uint8)
    return RgbdFrame(rgb=rgb, depth=depth, labels=labels if with_labels else np.zeros((0, 0), np.int32),
                     timestamp=t, source="test")


class FakeOpenVocabBackend:
    """What a GLEE / Grounded-SAM adapter returns: free text, scores, masks and boxes."""

    name = "fake open-vocabulary"

    def __init__(self):
        self.requests = []

    def segment_instances(self, req):
        self.requests.append(req)
        h, w = req.rgb.shape[:2]
        m = np.zeros((h, w), bool)
        m[20:40, 30:50] = True
        return [SegmentInstance(label="sectional sofa", score=0.85, mask=m),
                SegmentInstance(label="tabby cat", score=0.6, box=(60.0, 45.0, 75.0, 58.0)),
                SegmentInstance(label="ceiling", score=0.99, box=(0.0, 0.0, float(w), 5.0))]


class RaisingBackend:
    name = "raising"

    def segment_instances(self, req):
        raise RuntimeError("GPU fell over")


@pytest.fixture(scope="module")
def fake_server():
    backend = FakeOpenVocabBackend()
    cfg = SegmenterServiceConfig(max_request_bytes=256 * 1024, token="s3cret")
    with ServerThread(create_app(backend, cfg)) as srv:
        srv.backend = backend
        yield srv


def _token_file(tmp_path, token="s3cret"):
    p = tmp_path / "token"
    p.write_text(token + "\n")
    return str(p)


def _client(srv, tmp_path, **kw):
    return RemoteSegmenter(RemoteSegmenterConfig(base_url=srv.base_url, token_file=_token_file(tmp_path), **kw))


@pytest.mark.parametrize("mask_format", ["rle", "png"])
def test_remote_instances_become_labels_aligned_with_depth(fake_server, tmp_path, mask_format):
    frame = _frame()
    with _client(fake_server, tmp_path, mask_format=mask_format) as seg:
        res, info = seg.segment_with_info(frame)
    assert res.labels.shape == frame.depth.shape
    assert (res.labels[20:40, 30:50] == categories.id_of("sofa")).all()
    assert (res.labels[45:58, 60:75] == categories.id_of("cat")).all()  # box at the wall's depth: whole box
    assert (res.labels[:5] == 0).all()  # "ceiling" is no category of ours
    assert info["labels"] == {"sectional sofa": "sofa", "tabby cat": "cat", "ceiling": "unknown"}
    assert info["backend"] == "fake open-vocabulary" and info["attempts"] == 1
    assert fake_server.backend.requests[-1].labels is None  # no ground truth leaves a real client


def _post(srv, body: bytes, headers=None):
    h = {"Content-Type": "application/json", "Authorization": "Bearer s3cret"}
    h.update(headers or {})
    return httpx.post(srv.base_url + "/segment", content=body, headers={k: v for k, v in h.items() if v is not None},
                      timeout=10.0, trust_env=False)


def _valid_body(**cfg):
    return encode_request(_frame(), RemoteSegmenterConfig(**cfg))


@pytest.mark.parametrize("case,status,needle", [
    ("no_token", 401, "missing bearer token"),
    ("wrong_token", 403, "invalid bearer token"),
    ("oversize", 413, "exceeds"),
    ("not_json", 400, "not a JSON object"),
    ("json_list", 400, "not a JSON object"),
    ("unknown_field", 422, "Extra inputs"),
    ("missing_image", 422, "image"),
    ("bad_base64", 422, "base64"),
    ("not_an_image", 422, "neither PNG nor JPEG"),
    ("bad_mask_format", 422, "mask_format"),
    ("depth_shape", 422, "differs from the image"),
    ("wrong_type", 415, "Content-Type"),
])
def test_service_4xx_paths(fake_server, case, status, needle):
    body, headers = _valid_body(), {}
    doc = json.loads(body)
    if case == "no_token":
        headers = {"Authorization": None}
    elif case == "wrong_token":
        headers = {"Authorization": "Bearer nope"}
    elif case == "oversize":
        body = b'{"image":"' + b"A" * (300 * 1024) + b'"}'
    elif case == "not_json":
        body = b"{not json"
    elif case == "json_list":
        body = b"[1, 2]"
    elif case == "unknown_field":
        body = json.dumps(dict(doc, pickle="x")).encode()
    elif case == "missing_image":
        body = json.dumps({k: v for k, v in doc.items() if k != "image"}).encode()
    elif case == "bad_base64":
        body = json.dumps(dict(doc, image="data:image/png;base64,@@@")).encode()
    elif case == "not_an_image":
        body = json.dumps(dict(doc, image="aGVsbG8gd29ybGQ=")).encode()
    elif case == "bad_mask_format":
        body = json.dumps(dict(doc, mask_format="pickle")).encode()
    elif case == "depth_shape":
        d = json.loads(_valid_body(send_depth=True))
        d["depth"]["shape"] = [10, 10]
        body = json.dumps(d).encode()
    elif case == "wrong_type":
        headers = {"Content-Type": "text/plain"}
    r = _post(fake_server, body, headers)
    assert r.status_code == status, r.text
    assert needle in r.json()["detail"]
    assert httpx.get(fake_server.base_url + "/health", headers={"Authorization": "Bearer s3cret"},
                     trust_env=False).json()["status"] == "ok"  # still serving


def test_client_errors_are_segmenter_errors_and_4xx_is_not_retried(tmp_path):
    with ServerThread(create_app(RaisingBackend())) as srv:
        with RemoteSegmenter(RemoteSegmenterConfig(base_url=srv.base_url, retries=2, backoff_s=0.0)) as seg:
            with pytest.raises(SegmenterError, match="GPU fell over"):
                seg.segment(_frame())
            assert seg.health()["counters"]["backend_errors"] == 3  # 5xx: retried
    with ServerThread(create_app(FakeOpenVocabBackend(), SegmenterServiceConfig(token="s3cret"))) as srv:
        with RemoteSegmenter(RemoteSegmenterConfig(base_url=srv.base_url, retries=2)) as seg:  # no token
            with pytest.raises(SegmenterError, match="HTTP 401"):
                seg.segment(_frame())
        with _client(srv, tmp_path) as seg:
            assert seg.health()["counters"]["client_errors"] == 1  # 401: not retried
    with RemoteSegmenter(RemoteSegmenterConfig(base_url="http://127.0.0.1:9", timeout_s=0.5, retries=0)) as seg:
        with pytest.raises(SegmenterError, match="failed after"):
            seg.segment(_frame())
    with pytest.raises(ValueError, match="base_url"):
        RemoteSegmenter(RemoteSegmenterConfig(base_url="ftp://x"))


def test_simulated_backends_behind_the_service():
    frame = _frame()
    with ServerThread(create_app(SimulatedInstanceBackend(GroundTruthSegmenter()))) as srv:
        with RemoteSegmenter(RemoteSegmenterConfig(base_url=srv.base_url, send_labels=True)) as seg:
            assert (seg.segment(frame).labels == frame.labels).all()
            assert seg.describe()["is_simulated"] is True
        with RemoteSegmenter(RemoteSegmenterConfig(base_url=srv.base_url)) as seg:  # no labels sent
            with pytest.raises(SegmenterError, match="HTTP 422.*labels"):
                seg.segment(frame)
    noisy = NoisySegmenter(seed=3)
    with ServerThread(create_app(SimulatedInstanceBackend(noisy, min_area_px=1))) as srv:
        cfg = RemoteSegmenterConfig(base_url=srv.base_url, send_labels=True, send_depth=True,
                                    rasterize=RasterizeConfig(min_score=0.0))
        with RemoteSegmenter(cfg) as seg:
            got = seg.segment(frame).labels
    want = noisy.segment(frame).labels
    assert (got == want).mean() > 0.99  # the same simulated segmenter, through instances


def test_segmenter_service_needs_neither_drake_nor_torch():
    import subprocess
    import sys
    from pathlib import Path

    # A GPU server runs the service from its own environment (no drake, its own torch).
    code = ("import sys; sys.modules['pydrake'] = None; sys.modules['torch'] = None; sys.modules['open3d'] = None; "
            "from systems.perception.remote_segmenter import create_app, RemoteSegmenter, RemoteSegmenterConfig, "
            "SimulatedInstanceBackend; from systems.perception.segmentation import GroundTruthSegmenter; "
            "create_app(SimulatedInstanceBackend(GroundTruthSegmenter())); RemoteSegmenter(RemoteSegmenterConfig()).close(); "
            "print('ok')")
    root = Path(__file__).resolve().parent.parent
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_labels_to_instances_round_trip():
    frame = _frame()
    names = {c.id: c.name.replace("_", " ") for c in categories.all_categories() if c.id}
    inst = labels_to_instances(frame.labels, None, names)
    res, _ = rasterize_instances(inst, frame.depth, frame.depth.shape, default_mapper(), RasterizeConfig(min_score=0))
    assert (res.labels == frame.labels).all()


# ------------------------------------------------------------------------------ TorchScript

torch = pytest.importorskip("torch")
torch.set_num_threads(1)


class _ColourNet(torch.nn.Module):
    """Tiny per-pixel classifier: class 0 background, 1 red things, 2 green things (logits)."""

    def __init__(self):
        super().__init__()
        self.conv = torch.nn.Conv2d(3, 3, 1)
        with torch.no_grad():
            self.conv.weight.copy_(torch.tensor([[0.0, 0.0, 0.0], [10.0, -10.0, 0.0], [-10.0, 10.0, 0.0]]).view(3, 3, 1, 1))
            self.conv.bias.copy_(torch.tensor([2.0, -3.0, -3.0]))
        self.pool = torch.nn.AvgPool2d(2)  # answers at half resolution

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.pool(self.conv(x))


class _IndexNet(torch.nn.Module):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x[:, 0] > 0.5).long()


def _colour_frame(h=40, w=60):
    rgb = np.zeros((h, w, 3), np.uint8)
    rgb[:, :20, 0] = 255  # red: left third
    rgb[:, 40:, 1] = 255  # green: right third
    return RgbdFrame(rgb=rgb, depth=np.full((h, w), 2.0, np.float32), timestamp=0.5)


def test_torchscript_segmenter_runs_a_user_model(tmp_path):
    from systems.perception.torchscript_segmenter import TorchScriptSegmenter, TorchScriptSegmenterConfig

    path = tmp_path / "seg.pt"
    torch.jit.save(torch.jit.script(_ColourNet()), str(path),
                   _extra_files={"class_names.json": json.dumps(["background", "armchair", "potted plant"])})
    seg = TorchScriptSegmenter(TorchScriptSegmenterConfig(model_path=str(path)))
    assert seg.describe()["mapped"] == {"background": "unknown", "armchair": "chair", "potted plant": "plant"}
    frame = _colour_frame()
    res = seg.segment(frame)
    assert res.labels.shape == frame.depth.shape and res.labels.dtype == np.int32
    assert (res.labels[:, :20] == categories.id_of("chair")).all()
    assert (res.labels[:, 40:] == categories.id_of("plant")).all()
    assert (res.labels[:, 20:40] == 0).all() and (res.confidence[:, 20:40] == 0).all()
    assert (res.confidence[:, :20] > 0.9).all()
    # a fixed input size; class names from the config override the file's
    seg2 = TorchScriptSegmenter(TorchScriptSegmenterConfig(model_path=str(path), input_size=[20, 30],
                                                           class_names=["background", "couch", "waste bin"]))
    res2 = seg2.segment(frame)
    assert (res2.labels[:, :18] == categories.id_of("sofa")).all() and (res2.labels[:, 42:] == categories.id_of("trash_can")).all()


def test_torchscript_index_output_and_contract_errors(tmp_path):
    from systems.perception.torchscript_segmenter import (TorchScriptSegmenter, TorchScriptSegmenterConfig,
                                                          TorchScriptSegmenterError)

    idx = tmp_path / "idx.pt"
    torch.jit.save(torch.jit.script(_IndexNet()), str(idx))
    seg = TorchScriptSegmenter(TorchScriptSegmenterConfig(model_path=str(idx), class_names=["wall", "cat"]))
    res = seg.segment(_colour_frame())
    assert (res.labels[:, :20] == categories.id_of("cat")).all() and (res.labels[:, 20:] == categories.id_of("wall")).all()
    with pytest.raises(TorchScriptSegmenterError, match="no class names"):
        TorchScriptSegmenter(TorchScriptSegmenterConfig(model_path=str(idx)))
    colour = tmp_path / "c.pt"
    torch.jit.save(torch.jit.script(_ColourNet()), str(colour))
    with pytest.raises(TorchScriptSegmenterError, match=r"expected \(1, 2, h, w\)"):
        TorchScriptSegmenter(TorchScriptSegmenterConfig(model_path=str(colour), class_names=["a", "b"]))
    with pytest.raises(TorchScriptSegmenterError, match="cannot load"):
        TorchScriptSegmenter(TorchScriptSegmenterConfig(model_path=str(tmp_path / "missing.pt"), class_names=["a"]))
    with pytest.raises(TorchScriptSegmenterError, match="colour image"):
        seg.segment(RgbdFrame(depth=np.ones((4, 4), np.float32), timestamp=1.0))


# ------------------------------------------------------------------------------ asynchronous stage


class FakeExecutor:
    """The SegmentationExecutor protocol on a fake clock: calls run only when the test says so
    (or at once with ``run_now``); an abandoned call that has not finished keeps the executor busy."""

    def __init__(self, run_now: bool = False):
        self.run_now = run_now
        self.now = 0.0
        self.runs = {}  # id -> the call
        self.done = {}  # id -> SegmentationPoll
        self.abandoned = set()
        self.submitted = 0

    def clock(self):
        return self.now

    def submit(self, run):
        if any(i not in self.done for i in self.abandoned):
            return None
        self.submitted += 1
        self.runs[self.submitted] = run
        if self.run_now:
            self.finish(self.submitted)
        return self.submitted

    def finish(self, job_id=None):
        from systems.perception.async_segmentation import SegmentationPoll

        job_id = max(self.runs) if job_id is None else job_id
        try:
            self.done[job_id] = SegmentationPoll(state="done", result=self.runs[job_id]())
        except Exception as e:  # noqa: BLE001
            self.done[job_id] = SegmentationPoll(state="done", error=f"{type(e).__name__}: {e}")

    def poll(self, job_id):
        from systems.perception.async_segmentation import SegmentationPoll

        if job_id in self.abandoned or job_id not in self.runs:
            return SegmentationPoll(state="unknown")
        return self.done.get(job_id, SegmentationPoll(state="running"))

    def abandon(self, job_id):
        self.abandoned.add(job_id)


class ConstSegmenter:
    def __init__(self, label="sofa"):
        self.label = categories.id_of(label)
        self.calls = 0

    def segment(self, frame):
        self.calls += 1
        d = np.asarray(frame.depth)
        return SegmentationResult(labels=np.full(d.shape, self.label, np.int32), confidence=np.ones(d.shape, np.float32))

    def describe(self):
        return {"segmenter": "const"}


def test_async_core_never_waits_counts_latency_timeouts_and_failures():
    import copy

    cfg = AsyncSegmentationConfig(timeout_s=1.0, max_label_age_s=0.5)
    seg, ex = ConstSegmenter(), FakeExecutor()
    step = lambda st, f, now: segmentation_step(st, f, now, seg, ex, cfg)  # noqa: E731
    st = SegmentationState()
    f0 = _frame(t=0.0, with_labels=False)
    st = step(st, f0, 0.0)
    assert st.status.submitted == 1 and st.status.in_flight and seg.calls == 0  # submitted, not run
    assert isinstance(st.job.job_id, int) and copy.deepcopy(st) is st  # only an id in the state
    # no labelled frame yet: the newest frame goes out with unknown labels of the depth's shape
    assert st.published.labels.shape == f0.depth.shape and not st.published.labels.any()
    assert st.status.stale_outputs == 1
    f1 = _frame(t=0.1, with_labels=False)
    st = step(st, f1, 0.1)
    assert st.status.submitted == 1 and st.published.timestamp == 0.1  # one call at a time
    ex.finish()
    st = step(st, f1, 0.2)
    assert st.status.completed == 1 and st.status.latencies_s == pytest.approx((0.2,))
    assert st.published.timestamp == 0.0 and (st.published.labels == categories.id_of("sofa")).all()  # its own frame
    assert st.status.submitted == 2  # the newest frame next
    # the segmenter hangs: abandoned after timeout_s (Drake time), counted; no new call while its thread runs
    f2 = _frame(t=0.3, with_labels=False)
    for now in (0.3, 0.8, 1.25, 1.5, 2.0):
        st = step(st, f2, now)
    assert st.status.timeouts == 1 and st.status.faults["timeout"] == 1 and st.status.submitted == 2
    assert not st.status.in_flight and ex.abandoned == {2}
    assert st.published.timestamp == 0.3 and not st.published.labels.any()  # labelled frame too old: geometry only
    ex.finish(2)  # the late answer is dropped, the executor takes calls again
    st = step(st, f2, 2.1)
    assert st.status.completed == 1 and st.status.submitted == 3
    # the executor's own clock abandons a call too (a Simulator running slower than real time)
    ex.now += 5.0
    st = step(st, f2, 2.2)
    assert st.status.timeouts == 2
    ex.finish(3)
    # a failing segmenter is counted, never raised
    seg_fail = ConstSegmenter()
    seg_fail.segment = lambda f: (_ for _ in ()).throw(RuntimeError("boom"))
    st = segmentation_step(st, _frame(t=2.3, with_labels=False), 2.3, seg_fail, ex, cfg)
    ex.finish()
    st = segmentation_step(st, _frame(t=2.3, with_labels=False), 2.4, seg_fail, ex, cfg)
    assert st.status.failed == 1 and "boom" in st.status.last_error and st.status.faults["segmenter_exception"] == 1


def test_threaded_executor_runs_off_the_loop_and_refuses_while_a_hung_call_runs():
    import threading

    from systems.perception.async_segmentation import ThreadedSegmentationExecutor

    gate = threading.Event()
    ex = ThreadedSegmentationExecutor()
    a = ex.submit(lambda: gate.wait(10) and "answer")
    assert ex.poll(a).state == "running" and ex.submit(lambda: 1) is None  # one thread at most
    ex.abandon(a)
    assert ex.poll(a).state == "unknown" and ex.submit(lambda: 1) is None  # its thread still runs
    gate.set()
    for _ in range(1000):  # the thread returns promptly once released (no timing assertion)
        b = ex.submit(lambda: 1 / 0)
        if b is not None:
            break
        threading.Event().wait(0.01)
    assert b is not None
    for _ in range(1000):
        if ex.poll(b).state == "done":
            break
        threading.Event().wait(0.01)
    assert ex.poll(b).error.startswith("ZeroDivisionError")


def _fake_camera(h=48, w=64):
    class Cam:
        def __init__(self):
            self.n = 0

        def poll(self, timeout_ms=0):
            self.n += 1
            depth = np.full((h, w), 2.0, np.float32)
            return {"rgb": np.zeros((h, w, 3), np.uint8), "depth": depth, "K": np.array(
                [[50.0, 0, w / 2], [0, 50.0, h / 2], [0, 0, 1]])}  # a real camera: no labels

    return Cam()


def _station(segmenter, executor, sc):
    from diagrams.hardware_station import HardwareStationConfig, MakeHardwareStation
    from models.go2.params import load_go2_params
    from systems.robot.go2_sdk import Go2Link, Go2SdkConfig

    class Client:
        def Move(self, *a):
            return 0

        def StopMove(self):
            return 0

    link = Go2Link(Go2SdkConfig(command_period=1e9), load_go2_params().limits, client=Client(),
                   subscribe=lambda h: None, clock=lambda: 0.0)
    link._closed = True
    link._thread.join(2.0)
    return MakeHardwareStation(sc, HardwareStationConfig(), link=link, camera=_fake_camera(),
                               segmenter=segmenter, segmenter_executor=executor)


def test_hardware_station_wires_a_segmenter_and_the_mapper_fault_disappears():
    from pydrake.systems.analysis import Simulator

    from scenes.scenario import load_scenario
    from systems.perception.mapper_config import MapperConfig
    from systems.perception.mapping import MapperState, integrate_frame
    from tests.test_hardware_station import SCENARIO

    sc = load_scenario(SCENARIO)

    def run(segmenter, executor):
        hw = _station(segmenter, executor, sc)
        ctx = hw.CreateDefaultContext()
        hw.GetInputPort("velocity_command").FixValue(ctx, [0.0, 0.0, 0.0])
        sim = Simulator(hw, ctx)
        sim.AdvanceTo(0.5)  # returns: nothing in the loop waits for the segmenter
        frame = hw.GetOutputPort("rgbd").Eval(ctx)
        faults = integrate_frame(MapperState(), frame, MapperConfig()).stats.faults
        return hw, ctx, frame, faults

    hw, ctx, frame, faults = run(None, None)  # no segmenter: the camera's 0x0 labels
    assert not hw.HasSubsystemNamed("segmentation") and faults.get("label_shape_mismatch") == 1
    seg = ConstSegmenter("cat")
    hw, ctx, frame, faults = run(seg, FakeExecutor(run_now=True))
    assert faults.get("label_shape_mismatch", 0) == 0
    assert frame.labels.shape == frame.depth.shape and (frame.labels == categories.id_of("cat")).all()
    stage = hw.GetSubsystemByName("segmentation")
    status = stage.GetOutputPort("segmentation_status").Eval(stage.GetMyContextFromRoot(ctx))
    assert status.segmenter == "const" and status.completed >= 10 and status.failed == 0
    # a segmenter that never answers: the loop runs on, frames go out with unknown labels, counted
    hung = FakeExecutor()
    hw, ctx, frame, faults = run(ConstSegmenter(), hung)
    status = hw.GetSubsystemByName("segmentation").GetOutputPort("segmentation_status").Eval(
        hw.GetSubsystemByName("segmentation").GetMyContextFromRoot(ctx))
    assert hung.submitted == 1 and status.completed == 0 and status.stale_outputs >= 10 and status.in_flight
    clone = ctx.Clone()  # a Context clone mid-call: only the job id is in it
    hung.finish(1)
    Simulator(hw, clone).AdvanceTo(0.6)
    st2 = hw.GetSubsystemByName("segmentation").GetOutputPort("segmentation_status").Eval(
        hw.GetSubsystemByName("segmentation").GetMyContextFromRoot(clone))
    assert st2.completed == 1 and hung.submitted >= 2
    assert faults.get("label_shape_mismatch", 0) == 0 and frame.labels.shape == frame.depth.shape and not frame.labels.any()
    assert frame.timestamp >= 0.5 - 2.5 / 30  # geometry stays fresh (at most one camera period behind the camera)


def test_segmenter_spec_factory(tmp_path):
    from systems.perception.segmenters import SegmenterSpec, make_segmenter_from_spec

    assert make_segmenter_from_spec(SegmenterSpec()) is None
    assert make_segmenter_from_spec(SegmenterSpec(kind="ground_truth")).describe()["segmenter"] == "ground_truth"
    remote = make_segmenter_from_spec(SegmenterSpec(kind="remote"))
    assert remote.describe()["segmenter"] == "remote"
    remote.close()
    with pytest.raises(ValueError, match="unknown segmenter kind"):
        make_segmenter_from_spec(SegmenterSpec(kind="glee"))
    with pytest.raises(ValueError, match="cannot load"):
        make_segmenter_from_spec(SegmenterSpec(kind="torchscript"))


# ------------------------------------------------------------------------------ the service's script


def _serve_script():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "scripts" / "serve_segmenter.py"
    spec = importlib.util.spec_from_file_location("serve_segmenter", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def make_fake_backend(config_text):
    """A --backend-factory target (tests.test_segmenters:make_fake_backend)."""
    return FakeOpenVocabBackend()


def test_serve_script_refuses_unsafe_setups_and_builds_backends(tmp_path, capsys):
    mod = _serve_script()
    assert mod.main(["--host", "0.0.0.0"]) == 2
    assert "without --token-file" in capsys.readouterr().err
    assert mod.main(["--backend", "torchscript"]) == 2
    assert "--model" in capsys.readouterr().err
    assert mod.main(["--token-file", str(tmp_path / "missing")]) == 2
    assert mod.main(["--backend-factory", "tests.test_segmenters:nope"]) == 2
    assert "cannot build the backend" in capsys.readouterr().err
    args = mod.build_parser().parse_args(["--backend-factory", "tests.test_segmenters:make_fake_backend"])
    assert type(mod.make_backend(args, None)).__name__ == "FakeOpenVocabBackend"
    b = mod.make_backend(mod.build_parser().parse_args(["--backend", "noisy", "--seed", "2"]), "spurious_rate: 0.0\n")
    assert b.needs_labels and b.segmenter.config.spurious_rate == 0.0


def test_station_segmenter_loads_from_yaml():
    from pydrake.common.yaml import yaml_load_typed

    from diagrams.hardware_station import HardwareStationConfig
    from systems.perception.segmenters import make_segmenter_from_spec

    cfg = yaml_load_typed(schema=HardwareStationConfig, data="""
segmenter:
  kind: remote
  remote:
    base_url: http://127.0.0.1:9
    prompts: [chair, couch]
    rasterize: {min_score: 0.5}
    labels: {min_similarity: 0.9, extra_phrases: {sofa: [davenport]}}
  stage: {timeout_s: 0.5}
""")
    seg = make_segmenter_from_spec(cfg.segmenter)
    try:
        assert seg.base_url == "http://127.0.0.1:9" and seg.label_mapper("davenport").category == "sofa"
        assert cfg.segmenter.stage.timeout_s == 0.5 and cfg.segmenter.remote.rasterize.min_score == 0.5
    finally:
        seg.close()


def test_a_users_torchscript_model_served_remotely(tmp_path):
    """Item 1 + 2 together: the TorchScript segmenter behind the service, a real client in front."""
    from systems.perception.remote_segmenter import SegmenterInstanceBackend
    from systems.perception.torchscript_segmenter import TorchScriptSegmenter, TorchScriptSegmenterConfig

    path = tmp_path / "seg.pt"
    torch.jit.save(torch.jit.script(_ColourNet()), str(path),
                   _extra_files={"class_names.json": json.dumps(["background", "armchair", "potted plant"])})
    backend = SegmenterInstanceBackend(TorchScriptSegmenter(TorchScriptSegmenterConfig(model_path=str(path))))
    assert not backend.needs_labels and backend.name == "torchscript"
    frame = _colour_frame()
    with ServerThread(create_app(backend)) as srv:
        with RemoteSegmenter(RemoteSegmenterConfig(base_url=srv.base_url)) as seg:
            labels = seg.segment(frame).labels
    assert (labels[:, :20] == categories.id_of("chair")).all() and (labels[:, 40:] == categories.id_of("plant")).all()
    assert (labels[:, 20:40] == 0).all()
