"""3DGS PLY reader/writer: round trips, hand-built files, malformed input and fuzzing."""

import io
import math
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from systems.imagination.world_models.ply_io import (C0, PlyFormatError, SplatCloud, read_ply, to_ply_bytes,
                                                     write_ply)

F32 = np.float32
STRUCT = {"char": "b", "uchar": "B", "short": "h", "ushort": "H", "int": "i", "uint": "I",
          "float": "f", "double": "d"}
CORE = (["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity"]
        + [f"scale_{i}" for i in range(3)] + [f"rot_{i}" for i in range(4)])


def make_ply(fmt, props, rows, before=(), after=(), comments=(), eol=b"\n"):
    """Build a PLY by hand. props: [(type, name)]; rows: list of value lists.

    before/after: extra elements [(name, [(type, name)], rows)], scalar properties only, or
    with a ('list', count_type, item_type, name) property whose row value is a list.
    """
    bo = {"binary_little_endian": "<", "binary_big_endian": ">"}.get(fmt)
    lines = [b"ply", f"format {fmt} 1.0".encode()] + [f"comment {c}".encode() for c in comments]
    elements = list(before) + [("vertex", props, rows)] + list(after)
    body = b""
    for name, eprops, erows in elements:
        lines.append(f"element {name} {len(erows)}".encode())
        for p in eprops:
            if p[0] == "list":
                lines.append(f"property list {p[1]} {p[2]} {p[3]}".encode())
            else:
                lines.append(f"property {p[0]} {p[1]}".encode())
        for r in erows:
            for p, v in zip(eprops, r):
                if p[0] == "list":
                    if bo:
                        body += struct.pack(bo + STRUCT[p[1]], len(v))
                        body += b"".join(struct.pack(bo + STRUCT[p[2]], x) for x in v)
                    else:
                        body += (" ".join([str(len(v))] + [repr(x) for x in v]) + " ").encode()
                elif bo:
                    body += struct.pack(bo + STRUCT[p[0]], v)
                else:
                    body += (repr(v) + " ").encode()
            if not bo:
                body += eol
    lines.append(b"end_header")
    return eol.join(lines) + eol + body


def tiny_rows():
    # Two Gaussians with values whose decoded form is easy to compute by hand.
    return [
        # x    y    z    dc0  dc1  dc2    opacity      scale (log)            rot (w x y z, unnormalised)
        [1.0, 2.0, 3.0, 0.0, 1.0, -1.0, 0.0, math.log(0.1), math.log(0.2), math.log(0.4), 2.0, 0.0, 0.0, 0.0],
        [-1.0, 0.5, 0.0, 5.0, -5.0, 0.5, math.log(3.0), 0.0, 0.0, 0.0, 0.0, 0.0, 3.0, 4.0],
    ]


def float_props(names):
    return [("float", n) for n in names]


def random_cloud(n, k, seed=0, normals=True, extras=True):
    rng = np.random.default_rng(seed)
    ex = {}
    if extras:
        ex = {"label": rng.integers(0, 50, n).astype(np.int32),
              "conf": rng.random(n).astype(np.float64),
              "flag": rng.integers(0, 2, n).astype(np.uint8)}
    return SplatCloud(
        means=rng.normal(size=(n, 3)), sh_dc=rng.normal(size=(n, 3)),
        sh_rest=rng.normal(size=(n, k, 3)) if k else None,
        opacity_logit=rng.normal(size=n), log_scales=rng.normal(-3, 1, size=(n, 3)),
        quats_wxyz=rng.normal(size=(n, 4)), normals=rng.normal(size=(n, 3)) if normals else None,
        extras=ex)


def assert_internal_free(exc_info):
    assert not str(exc_info.value).startswith("internal"), str(exc_info.value)


# --------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("k", [0, 3, 15])
def test_roundtrip_standard_layout(tmp_path, k):
    cloud = random_cloud(57, k)
    path = tmp_path / "c.ply"
    write_ply(path, cloud)
    for src in (path, str(path), path.read_bytes(), bytearray(path.read_bytes()),
                memoryview(path.read_bytes()), io.BytesIO(path.read_bytes())):
        back = read_ply(src)
        assert back.allclose(cloud, rtol=0, atol=0)
        assert back.num_rest == k
        assert back.info["sh_layout"] == "standard"
        assert back.info["format"] == "binary_little_endian"
        np.testing.assert_array_equal(back.normals, cloud.normals)
        assert back.extras["label"].dtype == np.int32 and back.extras["flag"].dtype == np.uint8
        assert back.extras["conf"].dtype == np.float64


def test_writer_field_order_and_defaults():
    cloud = random_cloud(4, 3, normals=False, extras=False)
    blob = to_ply_bytes(cloud)
    header = blob[:blob.index(b"end_header")].decode().splitlines()
    props = [ln.split()[-1] for ln in header if ln.startswith("property")]
    assert props == (["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
                     + [f"f_rest_{i}" for i in range(9)]
                     + ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"])
    assert header[1] == "format binary_little_endian 1.0"
    back = read_ply(blob)
    np.testing.assert_array_equal(back.normals, np.zeros((4, 3), F32))
    # f_rest on disk is channel-major: f_rest_{c*K + k}.
    body = np.frombuffer(blob[blob.index(b"end_header\n") + 11:], "<f4").reshape(4, -1)
    assert body[1, 9 + 1 * 3 + 2] == cloud.sh_rest[1, 2, 1]


@pytest.mark.parametrize("sh_layout", ["channel_minor", "channel_major"])
def test_roundtrip_flashworld_layout(sh_layout):
    cloud = random_cloud(33, 8, extras=False)
    blob = to_ply_bytes(cloud, flashworld_layout=True, sh_layout=sh_layout)
    header = blob[:blob.index(b"end_header")].decode()
    assert "f_rest" not in header and "f_dc_26" in header and "f_dc_27" not in header
    back = read_ply(blob, sh_layout=sh_layout)
    assert back.info["sh_layout"] == f"flashworld_{sh_layout}"
    assert back.allclose(cloud, rtol=0, atol=0)
    # Reading with the other layout scrambles the higher coefficients (and DC for major/minor).
    other = "channel_major" if sh_layout == "channel_minor" else "channel_minor"
    assert not read_ply(blob, sh_layout=other).allclose(cloud)


def test_flashworld_pads_low_degree_and_refuses_degree3():
    c0 = random_cloud(5, 0, extras=False)
    back = read_ply(to_ply_bytes(c0, flashworld_layout=True))
    assert back.num_rest == 8 and np.all(back.sh_rest == 0) and back.allclose(c0)
    with pytest.raises(ValueError):
        to_ply_bytes(random_cloud(5, 15), flashworld_layout=True)


def test_flashworld_coefficient_mapping_by_hand():
    names = ["x", "y", "z"] + [f"f_dc_{i}" for i in range(27)] + CORE[6:]
    row = [0.0, 0.0, 0.0] + [float(i) for i in range(27)] + [0.0] * 3 + [0.0] * 3 + [1.0, 0, 0, 0]
    blob = make_ply("binary_little_endian", float_props(names), [row])
    minor = read_ply(blob)  # default: FlashWorld's own order, f_dc_{3k+c}
    np.testing.assert_array_equal(minor.sh_dc[0], [0, 1, 2])
    np.testing.assert_array_equal(minor.sh_rest[0, 0], [3, 4, 5])
    np.testing.assert_array_equal(minor.sh_rest[0, 7], [24, 25, 26])
    major = read_ply(blob, sh_layout="channel_major")  # f_dc_{9c+k}
    np.testing.assert_array_equal(major.sh_dc[0], [0, 9, 18])
    np.testing.assert_array_equal(major.sh_rest[0, 0], [1, 10, 19])
    assert minor.sh_degree == 2


def test_standard_frest_mapping_by_hand():
    names = CORE[:6] + [f"f_rest_{i}" for i in range(9)] + CORE[6:]
    row = [0.0] * 6 + [float(i) for i in range(9)] + [0.0] * 4 + [1.0, 0, 0, 0]
    back = read_ply(make_ply("binary_little_endian", float_props(names), [row]))
    assert back.num_rest == 3 and back.sh_degree == 1
    for k in range(3):
        for c in range(3):
            assert back.sh_rest[0, k, c] == c * 3 + k


# --------------------------------------------------------------------------- hand-built file


def test_tiny_hand_built_binary_decodes_to_hand_computed_values():
    blob = make_ply("binary_little_endian", float_props(CORE), tiny_rows(), comments=["hand made"])
    c = read_ply(blob)
    assert len(c) == 2 and c.normals is None and c.sh_rest is None and c.extras == {}
    assert c.info["comments"] == ["hand made"]
    np.testing.assert_allclose(c.means, [[1, 2, 3], [-1, 0.5, 0]])
    # colour = clip(0.5 + C0*dc, 0, 1)
    np.testing.assert_allclose(c.colors_rgb(), [[0.5, 0.5 + C0, 0.5 - C0], [1.0, 0.0, 0.5 + 0.5 * C0]],
                               rtol=1e-6)
    np.testing.assert_allclose(c.opacities(), [0.5, 0.75], rtol=1e-6)  # sigmoid(log 3) = 3/4
    np.testing.assert_allclose(c.scales(), [[0.1, 0.2, 0.4], [1, 1, 1]], rtol=1e-6)
    np.testing.assert_allclose(c.radii(), [0.4, 1.0], rtol=1e-6)
    np.testing.assert_allclose(c.radii("geomean"), [(0.1 * 0.2 * 0.4) ** (1 / 3), 1.0], rtol=1e-6)
    np.testing.assert_array_equal(c.quats_wxyz, [[2, 0, 0, 0], [0, 0, 3, 4]])  # kept unnormalised
    np.testing.assert_allclose(c.quats_normalized(), [[1, 0, 0, 0], [0, 0, 0.6, 0.8]], rtol=1e-6)


@pytest.mark.parametrize("fmt", ["ascii", "binary_big_endian"])
def test_ascii_and_big_endian_match_little_endian(fmt):
    props = float_props(CORE[:3]) + [("double", "nx"), ("double", "ny"), ("double", "nz")] \
        + float_props(CORE[3:]) + [("uchar", "label"), ("short", "tid")]
    rows = [r[:3] + [0.0, 0.0, 1.0] + r[3:] + [7, -1] for r in tiny_rows()]
    ref = read_ply(make_ply("binary_little_endian", props, rows))
    got = read_ply(make_ply(fmt, props, rows))
    assert got.info["format"] == fmt
    assert got.allclose(ref, rtol=0, atol=0)
    np.testing.assert_array_equal(got.normals, [[0, 0, 1], [0, 0, 1]])
    assert got.extras["label"].dtype == np.uint8 and list(got.extras["tid"]) == [-1, -1]
    assert got.extras["tid"].dtype == np.int16


def test_ascii_crlf_and_obj_info():
    blob = make_ply("ascii", float_props(CORE), tiny_rows(), comments=["a", "b"], eol=b"\r\n")
    blob = blob.replace(b"comment b", b"obj_info b")
    c = read_ply(blob)
    assert len(c) == 2 and c.info["comments"] == ["a", "b"]
    np.testing.assert_allclose(c.opacities(), [0.5, 0.75], rtol=1e-6)


def test_from_simple_inverse_maps():
    means = np.array([[0, 0, 0], [1, 2, 3.0]])
    colors = np.array([[0.2, 0.5, 0.9], [1.0, 0.0, 0.3]])
    c = SplatCloud.from_simple(means, colors, [0.05, 0.3], [0.25, 0.99])
    np.testing.assert_allclose(c.colors_rgb(), colors, atol=1e-6)
    np.testing.assert_allclose(c.opacities(), [0.25, 0.99], atol=1e-6)
    np.testing.assert_allclose(c.radii(), [0.05, 0.3], rtol=1e-6)
    np.testing.assert_allclose(c.radii("geomean"), [0.05, 0.3], rtol=1e-6)
    np.testing.assert_array_equal(c.quats_wxyz, [[1, 0, 0, 0]] * 2)
    assert read_ply(to_ply_bytes(c)).allclose(c, rtol=0, atol=0)
    # Extreme opacities stay finite.
    e = SplatCloud.from_simple(means, colors, 0.1, [0.0, 1.0])
    assert np.all(np.isfinite(e.opacity_logit))
    with pytest.raises(ValueError):
        SplatCloud.from_simple(means, colors, [0.1, 0.0], [0.5, 0.5])
    with pytest.raises(ValueError):
        SplatCloud.from_simple(means, colors, [0.1, np.nan], [0.5, 0.5])


def test_conversions_stay_finite_for_extreme_values():
    c = SplatCloud(means=np.zeros((2, 3)), sh_dc=np.zeros((2, 3)), opacity_logit=[1e30, -1e30],
                   log_scales=[[500, 0, 0], [-500, 0, 0]], quats_wxyz=np.zeros((2, 4)))
    for arr in (c.opacities(), c.scales(), c.radii(), c.radii("geomean"), c.quats_normalized()):
        assert np.all(np.isfinite(arr))
    np.testing.assert_array_equal(c.quats_normalized(), [[1, 0, 0, 0]] * 2)


# --------------------------------------------------------------------------- other elements


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
def test_sized_elements_before_and_lists_after_vertex_are_skipped(fmt):
    before = [("camera", [("float", "fx"), ("uchar", "id"), ("double", "t")],
               [[500.0, 1, 0.5], [600.0, 2, 1.5], [700.0, 3, 2.5]])]
    after = [("face", [("list", "uchar", "int", "vertex_indices")], [[[0, 1, 2]], [[2, 1, 0, 3]]])]
    blob = make_ply(fmt, float_props(CORE), tiny_rows(), before=before, after=after)
    c = read_ply(blob)
    assert len(c) == 2
    np.testing.assert_allclose(c.opacities(), [0.5, 0.75], rtol=1e-6)
    assert c.info["elements"] == [("camera", 3), ("vertex", 2), ("face", 2)]


def test_ascii_list_element_before_vertex_is_walked():
    before = [("face", [("uchar", "flag"), ("list", "uchar", "int", "idx")], [[1, [0, 1, 2]], [0, []]])]
    c = read_ply(make_ply("ascii", float_props(CORE), tiny_rows(), before=before))
    np.testing.assert_allclose(c.means[1], [-1, 0.5, 0])


def test_binary_list_element_before_vertex_is_rejected():
    before = [("face", [("list", "uchar", "int", "idx")], [[[0, 1, 2]]])]
    with pytest.raises(PlyFormatError, match="precedes 'vertex'"):
        read_ply(make_ply("binary_little_endian", float_props(CORE), tiny_rows(), before=before))


# --------------------------------------------------------------------------- malformed input


def _good():
    return make_ply("binary_little_endian", float_props(CORE), tiny_rows())


def _hdr_swap(old, new):
    return _good().replace(old, new, 1)


MALFORMED = {
    "empty": b"",
    "no_magic": b"plx\n" + _good()[4:],
    "magic_not_alone": _hdr_swap(b"ply\n", b"ply 2\n"),
    "not_ply_at_all": b"\x89PNG\r\n\x1a\n" + bytes(64),
    "missing_end_header": _good()[:_good().index(b"end_header")],
    "end_header_without_newline": _good()[:_good().index(b"end_header") + 10],
    "unknown_format": _hdr_swap(b"binary_little_endian", b"binary_middle_endian"),
    "bad_version": _hdr_swap(b"1.0", b"2.0"),
    "no_format_line": _hdr_swap(b"format binary_little_endian 1.0\n", b""),
    "two_format_lines": _hdr_swap(b"format binary_little_endian 1.0\n",
                                  b"format binary_little_endian 1.0\nformat ascii 1.0\n"),
    "bad_property_type": _hdr_swap(b"property float x", b"property float16 x"),
    "bad_list_count_type": make_ply("binary_little_endian", float_props(CORE), tiny_rows()).replace(
        b"property float x", b"property list float int x"),
    "list_on_vertex": make_ply("binary_little_endian", float_props(CORE) + [("list", "uchar", "int", "l")],
                               [r + [[1]] for r in tiny_rows()]),
    "list_on_vertex_ascii": make_ply("ascii", float_props(CORE) + [("list", "uchar", "int", "l")],
                                     [r + [[1]] for r in tiny_rows()]),
    "property_before_element": _hdr_swap(b"element vertex 2\n", b"property float w\nelement vertex 2\n"),
    "unknown_keyword": _hdr_swap(b"element vertex", b"elephant vertex"),
    "negative_count": _hdr_swap(b"element vertex 2", b"element vertex -2"),
    "float_count": _hdr_swap(b"element vertex 2", b"element vertex 2.0"),
    "duplicate_property": _hdr_swap(b"property float y\n", b"property float x\n"),
    "duplicate_element": _hdr_swap(b"element vertex 2\n", b"element vertex 2\nelement vertex 0\n"),
    "truncated_body": _good()[:-5],
    "truncated_body_ascii": make_ply("ascii", float_props(CORE), tiny_rows())[:-20],
    "count_above_max": _hdr_swap(b"element vertex 2", b"element vertex 20000001"),
    "count_times_stride_too_big": _hdr_swap(b"element vertex 2", b"element vertex 19999999"),
    "huge_count": _hdr_swap(b"element vertex 2", b"element vertex 9999999999999999999"),
    "huge_other_element": make_ply("binary_little_endian", float_props(CORE), tiny_rows(),
                                   before=[("junk", [("double", "a")], [[1.0]])]).replace(
        b"element junk 1", b"element junk 900000000000"),
    "truncated_other_element_after": make_ply("binary_little_endian", float_props(CORE), tiny_rows(),
                                              after=[("junk", [("double", "a")], [[1.0]])])[:-3],
    "no_vertex_element": _hdr_swap(b"element vertex 2", b"element vortex 2"),
    "missing_opacity": make_ply("binary_little_endian",
                                float_props([n for n in CORE if n != "opacity"]),
                                [r[:6] + r[7:] for r in tiny_rows()]),
    "missing_f_dc": make_ply("binary_little_endian", float_props([n for n in CORE if n != "f_dc_2"]),
                             [r[:5] + r[6:] for r in tiny_rows()]),
    "noncontiguous_f_rest": make_ply("binary_little_endian",
                                     float_props(CORE + ["f_rest_0", "f_rest_1", "f_rest_3"]),
                                     [r + [0.0, 0.0, 0.0] for r in tiny_rows()]),
    "f_rest_not_multiple_of_3": make_ply("binary_little_endian", float_props(CORE + ["f_rest_0"]),
                                         [r + [0.0] for r in tiny_rows()]),
    "flashworld_with_f_rest": make_ply(
        "binary_little_endian", float_props(CORE + ["f_dc_3", "f_dc_4", "f_dc_5", "f_rest_0",
                                                    "f_rest_1", "f_rest_2"]),
        [r + [0.0] * 6 for r in tiny_rows()]),
    "nan_value": make_ply("binary_little_endian", float_props(CORE),
                          [tiny_rows()[0], [float("nan")] + tiny_rows()[1][1:]]),
    "inf_value_ascii": make_ply("ascii", float_props(CORE),
                                [tiny_rows()[0], tiny_rows()[1][:6] + [float("inf")] + tiny_rows()[1][7:]]),
    "double_overflowing_float32": make_ply("binary_little_endian",
                                           [("double", "x")] + float_props(CORE[1:]),
                                           [[1e300] + tiny_rows()[0][1:]]),
    "ascii_non_numeric": make_ply("ascii", float_props(CORE), tiny_rows()).replace(b"2.0 ", b"two ", 1),
    "ascii_int_not_integral": make_ply("ascii", float_props(CORE) + [("uchar", "l")],
                                       [r + [3] for r in tiny_rows()]).replace(b" 3 ", b" 3.5 ", 1),
    "ascii_int_out_of_range": make_ply("ascii", float_props(CORE) + [("uchar", "l")],
                                       [r + [3] for r in tiny_rows()]).replace(b" 3 ", b" 300 ", 1),
    "non_ascii_header": _hdr_swap(b"property float x", "property float \u00e9".encode()),
}


@pytest.mark.parametrize("name", sorted(MALFORMED))
def test_malformed_raises_ply_format_error(name):
    with pytest.raises(PlyFormatError) as exc_info:
        read_ply(MALFORMED[name])
    assert_internal_free(exc_info)


def test_header_size_limit_and_configurable_max_vertices():
    blob = _good()
    with pytest.raises(PlyFormatError, match="end_header"):
        read_ply(blob, max_header_bytes=40)
    with pytest.raises(PlyFormatError, match="limit 1"):
        read_ply(blob, max_vertices=1)
    assert len(read_ply(blob, max_vertices=2)) == 2


def test_nonfinite_drop_counts_rows():
    rows = tiny_rows() + [[float("nan")] + tiny_rows()[0][1:], tiny_rows()[0][:13] + [float("-inf")]]
    props = float_props(CORE) + [("float", "nx"), ("float", "ny"), ("float", "nz")]
    rows = [r + [float("nan"), 0.0, 1.0] if i == 1 else r + [0.0, 0.0, 1.0] for i, r in enumerate(rows)]
    blob = make_ply("binary_little_endian", props, rows)
    with pytest.raises(PlyFormatError, match="2 of 4"):
        read_ply(blob)
    c = read_ply(blob, nonfinite="drop")
    assert len(c) == 2 and c.info["n_dropped_nonfinite"] == 2 and c.info["n_input"] == 4
    assert c.info["n_normals_sanitised"] == 1
    np.testing.assert_array_equal(c.normals[1], [0, 0, 1])
    np.testing.assert_allclose(c.opacities(), [0.5, 0.75], rtol=1e-6)


def test_bad_arguments_are_not_format_errors():
    with pytest.raises(TypeError):
        read_ply(12345)
    with pytest.raises(ValueError):
        read_ply(_good(), nonfinite="ignore")
    with pytest.raises(ValueError):
        read_ply(_good(), sh_layout="rgb")
    with pytest.raises(FileNotFoundError):
        read_ply("/nonexistent/dir/file.ply")


# --------------------------------------------------------------------------- fuzzing

FUZZ_SEED = make_ply(
    "binary_little_endian", float_props(CORE + ["f_rest_0", "f_rest_1", "f_rest_2", "nx", "ny", "nz"]),
    [r + [0.1, 0.2, 0.3, 0.0, 0.0, 1.0] for r in tiny_rows()],
    before=[("cam", [("uchar", "a"), ("double", "b")], [[1, 2.0]])],
    after=[("face", [("list", "uchar", "int", "vi")], [[[0, 1]]])])
FUZZ_SEED_ASCII = make_ply("ascii", float_props(CORE), tiny_rows(),
                           before=[("f", [("list", "uchar", "int", "vi")], [[[0, 1]], [[2]]])])
HEADER_WORDS = [b"ply", b"format", b"ascii", b"binary_big_endian", b"element", b"vertex", b"property",
                b"list", b"uchar", b"float", b"double", b"int", b"end_header", b"comment", b"-1", b"0",
                b"1", b"99999999999999", b"\n", b"\r\n", b" ", b"nan", b"inf", b"f_dc_3", b"f_rest_1"]


def _only_format_errors(blob, **kw):
    try:
        c = read_ply(blob, **kw)
    except PlyFormatError as exc:
        assert not str(exc).startswith("internal"), str(exc)
        return
    # Whatever was accepted is a well-formed, finite cloud.
    assert c.means.dtype == F32 and c.means.shape == (len(c), 3)
    assert np.all(np.isfinite(c.means)) and np.all(np.isfinite(c.opacity_logit))
    assert np.all(np.isfinite(c.colors_rgb())) and np.all(np.isfinite(c.radii()))


FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@FUZZ
@given(st.binary(max_size=400))
def test_fuzz_random_bytes(blob):
    _only_format_errors(blob)
    _only_format_errors(b"ply\n" + blob)
    _only_format_errors(b"ply\nformat binary_little_endian 1.0\n" + blob, nonfinite="drop")


@FUZZ
@given(st.sampled_from([FUZZ_SEED, FUZZ_SEED_ASCII]),
       st.lists(st.tuples(st.integers(0, 10 ** 6), st.integers(0, 255)), max_size=6),
       st.integers(0, 10 ** 6), st.booleans())
def test_fuzz_byte_mutations_and_truncations(seed, flips, cut, truncate):
    b = bytearray(seed)
    for pos, val in flips:
        b[pos % len(b)] = val
    if truncate:
        b = b[:cut % (len(b) + 1)]
    _only_format_errors(bytes(b))
    _only_format_errors(bytes(b), nonfinite="drop", sh_layout="channel_major")


@FUZZ
@given(st.sampled_from([FUZZ_SEED, FUZZ_SEED_ASCII]),
       st.lists(st.tuples(st.integers(0, 10 ** 6), st.sampled_from(HEADER_WORDS), st.booleans()),
                min_size=1, max_size=4))
def test_fuzz_header_token_edits(seed, edits):
    end = seed.index(b"end_header")
    head, body = bytearray(seed[:end]), seed[end:]
    for pos, word, replace in edits:
        p = pos % (len(head) + 1)
        if replace:
            q = head.find(b" ", p)
            q = len(head) if q < 0 else q
            head[p:q] = word
        else:
            head[p:p] = word
    _only_format_errors(bytes(head) + body)


def test_a_nul_byte_in_a_header_name_is_a_format_error():
    # Found by the byte-mutation fuzz (CI, flips=[(500, 0)]): "property float \x00y" is ASCII and
    # str.split keeps the NUL in the name, which the SplatCloud then refused as an internal error.
    head, sep, body = FUZZ_SEED.partition(b"end_header\n")
    for old, new in ((b"property float y\n", b"property float \x00y\n"), (b"element cam 1\n", b"element c\x00m 1\n")):
        assert old in head
        with pytest.raises(PlyFormatError) as exc:
            read_ply(head.replace(old, new, 1) + sep + body)
        assert "must be printable ASCII" in str(exc.value) and not str(exc.value).startswith("internal")
