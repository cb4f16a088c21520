"""Pure-numpy reader/writer for 3D Gaussian Splatting PLY files (no plyfile / GPL code).

Formats
-------
Read: ``ascii 1.0``, ``binary_little_endian 1.0`` and ``binary_big_endian 1.0``.
Write: ``binary_little_endian 1.0`` only.

The ``vertex`` element carries one Gaussian per row:

==================  =======================================================================
property            meaning
==================  =======================================================================
x y z               mean (required)
nx ny nz            normal (optional; 3DGS writes zeros)
f_dc_0..2           DC SH coefficient of R, G, B (required)
f_rest_0..M-1       higher SH coefficients, M = 3*K, **channel-major** as in the reference
                    3DGS code: ``f_rest_{c*K + k}`` is channel c, coefficient k+1 (optional)
opacity             logit of the opacity (required)
scale_0..2          log of the per-axis standard deviation (required)
rot_0..3            quaternion, real first (w x y z), not necessarily normalised (required)
anything else       scalar properties kept verbatim in ``SplatCloud.extras``
==================  =======================================================================

FlashWorld variant
------------------
FlashWorld (imlixinyang/FlashWorld, ``utils.export_ply_for_gaussians``) writes *all* SH
coefficients as ``f_dc_0 .. f_dc_{3(d+1)^2-1}`` (27 fields for its SH degree 2) and no
``f_rest_*``. A vertex element with more than three ``f_dc_*`` fields and no ``f_rest_*`` is
read as this variant. Coefficient order is selected by ``sh_layout``:

* ``"channel_minor"`` (default): ``f_dc_{3*k + c}`` = coefficient k of channel c, so
  ``f_dc_0..2`` are the DC terms of R, G, B. This is what FlashWorld does: its Gaussian head
  (``models/reconstruction_model.py``, ``PixelAligned3DGS``) gives the first three feature
  channels the "sh 0" learning rate, its renderer (``models/render.py``) reshapes the feature
  vector to ``(-1, (d+1)**2, 3)`` before calling gsplat, and the exporter writes
  ``feature.flatten(start_dim=1)`` of that same vector, i.e. coefficient-major/channel-minor.
* ``"channel_major"``: ``f_dc_{c*(d+1)^2 + k}`` (DC terms at 0, 9, 18), the 3DGS ``f_rest``
  convention applied to all coefficients; for files from other tools.

Conventions of :class:`SplatCloud` (struct of arrays, float32):
``colors_rgb() = clip(0.5 + C0 * sh_dc, 0, 1)`` with ``C0 = 0.28209479177387814``,
``opacities() = sigmoid(opacity_logit)``, ``scales() = exp(log_scales)``, and ``radii()`` = the
largest of the three scales by default (conservative for occupancy; ``mode="geomean"`` gives the
volume-equivalent radius).

Robustness: every problem with the *file* raises :class:`PlyFormatError` (a ``ValueError``
subclass) with a message saying what is wrong; no array is allocated from a header count before
the count has been checked against ``max_vertices`` and the bytes (or tokens) actually present.
Problems opening a path (missing file, permissions) stay ``OSError``; wrong argument types stay
``TypeError``.
"""

from __future__ import annotations

import io
import os
import re
import statistics
import tempfile
import time
from dataclasses import dataclass, field
from typing import Any, BinaryIO, Dict, List, Optional, Tuple, Union

import numpy as np

__all__ = [
    "C0",
    "PlyFormatError",
    "SplatCloud",
    "read_ply",
    "write_ply",
    "to_ply_bytes",
    "bench_ply",
    "DEFAULT_MAX_VERTICES",
]

C0 = 0.28209479177387814
DEFAULT_MAX_VERTICES = 20_000_000
DEFAULT_MAX_HEADER_BYTES = 1 << 20  # 1 MiB of header text is already absurd
_MAX_OTHER_ELEMENT_COUNT = 1 << 40  # still checked against the bytes/tokens present
_LOG_SCALE_CLIP = 30.0  # exp(30) ~ 1e13 m: keeps scales() finite in float32
_OPACITY_EPS = 1e-6

SHLayout = str  # "channel_minor" | "channel_major"
_SH_LAYOUTS = ("channel_minor", "channel_major")

# PLY scalar type name -> numpy type code (without byte order).
_PLY_TYPES = {
    "char": "i1", "int8": "i1",
    "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4",
    "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4",
    "double": "f8", "float64": "f8",
}
# numpy dtype -> PLY type name used when writing extras.
_NP_TO_PLY = {
    np.dtype("int8"): "char", np.dtype("uint8"): "uchar",
    np.dtype("int16"): "short", np.dtype("uint16"): "ushort",
    np.dtype("int32"): "int", np.dtype("uint32"): "uint",
    np.dtype("float32"): "float", np.dtype("float64"): "double",
}
_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
_NAME_RE = re.compile(r"^[!-~]+$")  # printable ASCII, no whitespace
_FDC_RE = re.compile(r"^f_dc_(0|[1-9][0-9]{0,5})$")
_FREST_RE = re.compile(r"^f_rest_(0|[1-9][0-9]{0,5})$")

Source = Union[bytes, bytearray, memoryview, str, "os.PathLike[str]", BinaryIO]


class PlyFormatError(ValueError):
    """The PLY data is malformed, truncated, absurd or not a 3DGS splat file."""


# --------------------------------------------------------------------------- data model


def _as_f32(name: str, a: Any, shape: Tuple[Optional[int], ...]) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float32)
    if arr.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, arr.shape)):
        want = "(" + ", ".join("?" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"SplatCloud.{name} must have shape {want}, got {arr.shape}")
    return arr


@dataclass(eq=False)
class SplatCloud:
    """Gaussian splats as a struct of float32 arrays (N Gaussians, K higher SH coefficients).

    ``sh_rest`` is ``None`` for SH degree 0, else (N, K, 3) with K = (d+1)^2 - 1, coefficient
    index first and channel (R, G, B) last. ``normals`` is ``None`` when the file had none.
    ``extras`` holds other scalar per-Gaussian properties by name (shape (N,), original dtype).
    ``info`` is provenance filled by :func:`read_ply` (format, layout, dropped counts, comments).
    Arrays are float32 but not necessarily C-contiguous: :func:`read_ply` returns views of one
    row-major buffer (use ``np.ascontiguousarray`` before handing them to code that needs it).
    """

    means: np.ndarray
    sh_dc: np.ndarray
    opacity_logit: np.ndarray
    log_scales: np.ndarray
    quats_wxyz: np.ndarray
    sh_rest: Optional[np.ndarray] = None
    normals: Optional[np.ndarray] = None
    extras: Dict[str, np.ndarray] = field(default_factory=dict)
    info: Dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.means = _as_f32("means", self.means, (None, 3))
        n = self.means.shape[0]
        self.sh_dc = _as_f32("sh_dc", self.sh_dc, (n, 3))
        self.opacity_logit = _as_f32("opacity_logit", self.opacity_logit, (n,))
        self.log_scales = _as_f32("log_scales", self.log_scales, (n, 3))
        self.quats_wxyz = _as_f32("quats_wxyz", self.quats_wxyz, (n, 4))
        if self.sh_rest is not None:
            self.sh_rest = _as_f32("sh_rest", self.sh_rest, (n, None, 3))
        if self.normals is not None:
            self.normals = _as_f32("normals", self.normals, (n, 3))
        extras = {}
        for k, v in dict(self.extras).items():
            if not isinstance(k, str) or not _NAME_RE.match(k):
                raise ValueError(f"extra property name {k!r} must be printable ASCII without spaces")
            v = np.asarray(v)
            if v.shape != (n,):
                raise ValueError(f"extra property {k!r} must have shape ({n},), got {v.shape}")
            if v.dtype == np.bool_:
                v = v.astype(np.uint8)
            extras[k] = np.ascontiguousarray(v)
        self.extras = extras

    # ---- basic queries
    def __len__(self) -> int:
        return int(self.means.shape[0])

    @property
    def num_rest(self) -> int:
        """K, the number of higher-order SH coefficients per channel."""
        return 0 if self.sh_rest is None else int(self.sh_rest.shape[1])

    @property
    def sh_degree(self) -> Optional[int]:
        """SH degree d if 1 + K is a perfect square (d+1)^2, else ``None``."""
        m = 1 + self.num_rest
        d = int(round(m ** 0.5)) - 1
        return d if (d + 1) ** 2 == m else None

    # ---- conversions
    def colors_rgb(self) -> np.ndarray:
        """View-independent colour (N, 3) in [0, 1]: clip(0.5 + C0 * sh_dc, 0, 1)."""
        return np.clip(0.5 + np.float32(C0) * self.sh_dc, 0.0, 1.0).astype(np.float32)

    def opacities(self) -> np.ndarray:
        """sigmoid(opacity_logit), (N,), computed without overflow."""
        x = self.opacity_logit.astype(np.float64)
        e = np.exp(-np.abs(x))
        out = np.where(x >= 0, 1.0 / (1.0 + e), e / (1.0 + e))
        return out.astype(np.float32)

    def scales(self) -> np.ndarray:
        """exp(log_scales), (N, 3); log-scales are clipped to +-30 so the result stays finite."""
        return np.exp(np.clip(self.log_scales, -_LOG_SCALE_CLIP, _LOG_SCALE_CLIP)).astype(np.float32)

    def radii(self, mode: str = "max") -> np.ndarray:
        """One radius per Gaussian (N,).

        ``"max"`` (default): the largest axis scale, an upper bound on the 1-sigma extent, which is
        the conservative choice for occupancy. ``"geomean"``: cube root of the product of the
        scales (the sphere of equal 1-sigma volume). Both equal the scale for isotropic Gaussians.
        """
        if mode == "max":
            return self.scales().max(axis=1) if len(self) else np.zeros(0, np.float32)
        if mode == "geomean":
            ls = np.clip(self.log_scales, -_LOG_SCALE_CLIP, _LOG_SCALE_CLIP)
            return np.exp(ls.mean(axis=1)).astype(np.float32)
        raise ValueError(f"radii mode must be 'max' or 'geomean', got {mode!r}")

    def quats_normalized(self) -> np.ndarray:
        """Unit quaternions (w x y z); a zero quaternion becomes the identity."""
        q = self.quats_wxyz.astype(np.float64)
        nrm = np.linalg.norm(q, axis=1, keepdims=True)
        out = np.where(nrm > 1e-12, q / np.where(nrm > 1e-12, nrm, 1.0), [1.0, 0.0, 0.0, 0.0])
        return out.astype(np.float32)

    @classmethod
    def from_simple(cls, means: Any, colors: Any, radii: Any, opacities: Any) -> "SplatCloud":
        """Build a valid degree-0 cloud from simple values (DESIGN §4 Gaussian struct).

        colors (N,3) in [0,1] -> sh_dc = (c - 0.5)/C0; radii (N,) > 0 -> isotropic log-scales;
        opacities (N,) in (0,1) -> logits (clipped to [1e-6, 1-1e-6]); identity quaternions.
        Non-finite inputs or non-positive radii raise ValueError.
        """
        means = np.asarray(means, dtype=np.float64)
        if means.ndim != 2 or means.shape[1] != 3:
            raise ValueError(f"means must be (N, 3), got {means.shape}")
        n = means.shape[0]
        colors = np.asarray(colors, dtype=np.float64)
        radii = np.asarray(radii, dtype=np.float64)
        radii = radii.reshape(-1) if radii.ndim else np.full(n, float(radii))  # scalar: broadcast
        opac = np.asarray(opacities, dtype=np.float64)
        opac = opac.reshape(-1) if opac.ndim else np.full(n, float(opac))
        if colors.shape != (n, 3) or radii.shape != (n,) or opac.shape != (n,):
            raise ValueError(
                f"from_simple: colors {colors.shape}, radii {radii.shape}, opacities {opac.shape} "
                f"do not match {n} means")
        for name, a in (("means", means), ("colors", colors), ("radii", radii), ("opacities", opac)):
            if not np.all(np.isfinite(a)):
                raise ValueError(f"from_simple: {name} contains NaN or inf")
        if np.any(radii <= 0):
            raise ValueError("from_simple: radii must be > 0")
        colors = np.clip(colors, 0.0, 1.0)
        p = np.clip(opac, _OPACITY_EPS, 1.0 - _OPACITY_EPS)
        quats = np.zeros((n, 4))
        quats[:, 0] = 1.0
        return cls(
            means=means,
            sh_dc=(colors - 0.5) / C0,
            opacity_logit=np.log(p) - np.log1p(-p),
            log_scales=np.repeat(np.log(radii)[:, None], 3, axis=1),
            quats_wxyz=quats,
        )

    def subset(self, index: Any) -> "SplatCloud":
        """A new cloud with rows ``index`` (boolean mask or integer indices)."""
        return SplatCloud(
            means=self.means[index], sh_dc=self.sh_dc[index], opacity_logit=self.opacity_logit[index],
            log_scales=self.log_scales[index], quats_wxyz=self.quats_wxyz[index],
            sh_rest=None if self.sh_rest is None else self.sh_rest[index],
            normals=None if self.normals is None else self.normals[index],
            extras={k: v[index] for k, v in self.extras.items()}, info=dict(self.info))

    def allclose(self, other: "SplatCloud", rtol: float = 1e-6, atol: float = 1e-6) -> bool:
        """Field-wise comparison (``info`` ignored; missing sh_rest == all-zero sh_rest)."""
        if len(self) != len(other):
            return False
        pairs = [(self.means, other.means), (self.sh_dc, other.sh_dc),
                 (self.opacity_logit, other.opacity_logit), (self.log_scales, other.log_scales),
                 (self.quats_wxyz, other.quats_wxyz)]
        a = self.sh_rest if self.sh_rest is not None else np.zeros((len(self), 0, 3), np.float32)
        b = other.sh_rest if other.sh_rest is not None else np.zeros((len(other), 0, 3), np.float32)
        k = max(a.shape[1], b.shape[1])
        a = np.concatenate([a, np.zeros((len(self), k - a.shape[1], 3), np.float32)], axis=1)
        b = np.concatenate([b, np.zeros((len(other), k - b.shape[1], 3), np.float32)], axis=1)
        pairs.append((a, b))
        if set(self.extras) != set(other.extras):
            return False
        pairs += [(self.extras[k_], other.extras[k_]) for k_ in self.extras]
        return all(x.shape == y.shape and np.allclose(x, y, rtol=rtol, atol=atol, equal_nan=True)
                   for x, y in pairs)


# --------------------------------------------------------------------------- header parsing


@dataclass
class _Prop:
    name: str
    code: Optional[str]  # numpy code for scalar props; None for list props
    count_code: Optional[str] = None
    item_code: Optional[str] = None

    @property
    def is_list(self) -> bool:
        return self.code is None


@dataclass
class _Element:
    name: str
    count: int
    props: List[_Prop] = field(default_factory=list)

    @property
    def has_list(self) -> bool:
        return any(p.is_list for p in self.props)

    @property
    def stride(self) -> int:
        return sum(int(p.code[1:]) for p in self.props)  # valid only without list props


@dataclass
class _Header:
    fmt: str
    elements: List[_Element]
    comments: List[str]
    body_offset: int


def _parse_count(tok: str, what: str) -> int:
    if not (tok.isascii() and tok.isdigit()) or len(tok) > 19:
        raise PlyFormatError(f"{what}: count {tok!r} is not a non-negative integer")
    return int(tok)


def _ply_type(tok: str, line_no: int) -> str:
    code = _PLY_TYPES.get(tok)
    if code is None:
        raise PlyFormatError(f"header line {line_no}: unknown property type {tok!r}")
    return code


def _parse_header(data: memoryview, max_header_bytes: int) -> _Header:
    limit = min(len(data), max_header_bytes)
    head = bytes(data[:limit])
    if not head.startswith(b"ply"):
        raise PlyFormatError("not a PLY file: missing 'ply' magic at the start")
    pos = 0
    line_no = 0
    fmt: Optional[str] = None
    elements: List[_Element] = []
    comments: List[str] = []
    names_seen: Dict[str, set] = {}
    while True:
        nl = head.find(b"\n", pos)
        if nl < 0:
            if limit < len(data):
                raise PlyFormatError(f"no 'end_header' within the first {max_header_bytes} bytes")
            raise PlyFormatError("truncated header: missing 'end_header'")
        raw = head[pos:nl]
        pos = nl + 1
        line_no += 1
        if raw.endswith(b"\r"):
            raw = raw[:-1]
        line = raw.decode("latin-1")
        if line_no == 1:
            if line.strip() != "ply":
                raise PlyFormatError("not a PLY file: first line is not 'ply'")
            continue
        toks = line.split()
        if not toks:
            continue  # tolerate blank lines
        kw = toks[0]
        if kw in ("comment", "obj_info"):
            comments.append(line[len(kw):].strip())
            continue
        if not line.isascii():
            raise PlyFormatError(f"header line {line_no}: non-ASCII characters")
        if kw == "end_header":
            if len(toks) != 1:
                raise PlyFormatError(f"header line {line_no}: junk after 'end_header'")
            break
        if kw == "format":
            if fmt is not None:
                raise PlyFormatError(f"header line {line_no}: second 'format' line")
            if len(toks) != 3 or toks[1] not in _FORMATS:
                raise PlyFormatError(f"header line {line_no}: unknown format {' '.join(toks[1:])!r}")
            if toks[2] not in ("1.0", "1"):
                raise PlyFormatError(f"header line {line_no}: unsupported PLY version {toks[2]!r}")
            fmt = toks[1]
        elif kw == "element":
            if len(toks) != 3:
                raise PlyFormatError(f"header line {line_no}: expected 'element <name> <count>'")
            name = toks[1]
            if not _NAME_RE.match(name):
                raise PlyFormatError(f"header line {line_no}: element name {name!r} must be printable ASCII")
            if any(e.name == name for e in elements):
                raise PlyFormatError(f"header line {line_no}: duplicate element {name!r}")
            elements.append(_Element(name, _parse_count(toks[2], f"element {name!r}")))
            names_seen[name] = set()
        elif kw == "property":
            if not elements:
                raise PlyFormatError(f"header line {line_no}: property before any element")
            el = elements[-1]
            if len(toks) >= 2 and toks[1] == "list":
                if len(toks) != 5:
                    raise PlyFormatError(
                        f"header line {line_no}: expected 'property list <count type> <type> <name>'")
                cc, ic, pname = _ply_type(toks[2], line_no), _ply_type(toks[3], line_no), toks[4]
                if cc[0] == "f":
                    raise PlyFormatError(f"header line {line_no}: list count type must be an integer")
                prop = _Prop(pname, None, cc, ic)
            else:
                if len(toks) != 3:
                    raise PlyFormatError(f"header line {line_no}: expected 'property <type> <name>'")
                prop = _Prop(toks[2], _ply_type(toks[1], line_no))
            if not _NAME_RE.match(prop.name):  # e.g. a NUL byte: ASCII, and str.split keeps it in the name
                raise PlyFormatError(f"header line {line_no}: property name {prop.name!r} must be printable ASCII")
            if prop.name in names_seen[el.name]:
                raise PlyFormatError(f"header line {line_no}: duplicate property {prop.name!r}")
            names_seen[el.name].add(prop.name)
            el.props.append(prop)
        else:
            raise PlyFormatError(f"header line {line_no}: unknown header keyword {kw!r}")
    if fmt is None:
        raise PlyFormatError("header has no 'format' line")
    return _Header(fmt, elements, comments, pos)


# --------------------------------------------------------------------------- body parsing


def _read_binary(data: memoryview, hdr: _Header, max_vertices: int) -> Dict[str, np.ndarray]:
    bo = _FORMATS[hdr.fmt]
    off = hdr.body_offset
    total = len(data)
    columns: Optional[Dict[str, np.ndarray]] = None
    for el in hdr.elements:
        is_vertex = el.name == "vertex"
        if el.has_list:
            if is_vertex:
                raise PlyFormatError("list properties on the vertex element are not supported")
            if columns is None:
                raise PlyFormatError(
                    f"element {el.name!r} has list properties and precedes 'vertex'; its size "
                    "is unknown so the vertex data cannot be located")
            break  # after the vertices: irrelevant, and its size cannot be checked cheaply
        limit = max_vertices if is_vertex else _MAX_OTHER_ELEMENT_COUNT
        if el.count > limit:
            raise PlyFormatError(f"element {el.name!r} count {el.count} exceeds the limit {limit}")
        stride = el.stride
        need = el.count * stride
        if need > total - off:
            raise PlyFormatError(
                f"truncated body: element {el.name!r} needs {el.count} x {stride} = {need} bytes, "
                f"only {total - off} remain")
        if is_vertex:
            columns = _decode_binary_vertices(data, off, el, bo)
        off += need
    if columns is None:
        raise PlyFormatError("no 'vertex' element in the header")
    return columns


class _Columns(dict):
    """name -> (N,) column; ``mat``/``index`` set when all columns are one (N, P) matrix."""

    mat: Optional[np.ndarray] = None
    index: Optional[Dict[str, int]] = None


def _decode_binary_vertices(data: memoryview, off: int, el: _Element, bo: str) -> Dict[str, np.ndarray]:
    n = el.count
    codes = {p.code for p in el.props}
    if codes == {"f4"} and el.props:
        # Fast path (every standard 3DGS file): one (N, P) float32 matrix, gathered row-wise.
        p = len(el.props)
        mat = np.frombuffer(data, dtype=bo + "f4", count=n * p, offset=off).reshape(n, p)
        cols = _Columns((pr.name, mat[:, i]) for i, pr in enumerate(el.props))
        cols.mat = mat
        cols.index = {pr.name: i for i, pr in enumerate(el.props)}
        return cols
    dt = np.dtype([(pr.name, bo + pr.code) for pr in el.props]) if el.props else np.dtype([])
    if dt.itemsize == 0:
        return {}
    rec = np.frombuffer(data, dtype=dt, count=n, offset=off)
    return {pr.name: rec[pr.name] for pr in el.props}


def _ascii_column(col: np.ndarray, pr: _Prop) -> np.ndarray:
    """Cast a float64 ascii column to the declared type (integers must be integral and in range)."""
    if pr.code[0] == "f":
        with np.errstate(over="ignore"):
            return col.astype(pr.code)
    info = np.iinfo(pr.code)
    if col.size and not (np.all(np.isfinite(col)) and np.all(col == np.round(col))
                         and col.min() >= info.min and col.max() <= info.max):
        raise PlyFormatError(f"ascii property {pr.name!r}: value not a valid {pr.code} integer")
    return col.astype(pr.code)


def _read_ascii(data: memoryview, hdr: _Header, max_vertices: int) -> Dict[str, np.ndarray]:
    toks = bytes(data[hdr.body_offset:]).split()
    ti = 0
    nt = len(toks)
    columns: Optional[Dict[str, np.ndarray]] = None
    for el in hdr.elements:
        is_vertex = el.name == "vertex"
        limit = max_vertices if is_vertex else _MAX_OTHER_ELEMENT_COUNT
        if el.count > limit:
            raise PlyFormatError(f"element {el.name!r} count {el.count} exceeds the limit {limit}")
        if el.has_list:
            if is_vertex:
                raise PlyFormatError("list properties on the vertex element are not supported")
            if columns is not None:
                break  # after the vertices: not needed
            if el.count > nt - ti:  # every row of a list element has >= 1 token
                raise PlyFormatError(f"truncated body: element {el.name!r} declares {el.count} rows")
            for _ in range(el.count):
                for pr in el.props:
                    if ti >= nt:
                        raise PlyFormatError(f"truncated body inside element {el.name!r}")
                    if pr.is_list:
                        t = toks[ti].decode("latin-1")
                        k = _parse_count(t, f"list length in element {el.name!r}")
                        ti += 1 + k
                    else:
                        ti += 1
                if ti > nt:
                    raise PlyFormatError(f"truncated body inside element {el.name!r}")
            continue
        p = len(el.props)
        need = el.count * p
        if need > nt - ti:
            raise PlyFormatError(
                f"truncated body: element {el.name!r} needs {el.count} x {p} = {need} values, "
                f"only {nt - ti} remain")
        if is_vertex:
            block = toks[ti:ti + need]
            try:
                vals = np.array(block, dtype=np.bytes_).astype(np.float64) if need else np.zeros(0)
            except (ValueError, OverflowError, TypeError, UnicodeError) as exc:
                raise PlyFormatError(f"ascii vertex data contains a non-numeric value ({exc})") from None
            mat = vals.reshape(el.count, p)
            columns = {pr.name: _ascii_column(mat[:, i], pr) for i, pr in enumerate(el.props)}
        ti += need
    if columns is None:
        raise PlyFormatError("no 'vertex' element in the header")
    return columns


# --------------------------------------------------------------------------- mapping to a cloud


def _indexed(names: List[str], rx: "re.Pattern[str]", what: str) -> List[str]:
    idx = sorted(int(rx.match(n).group(1)) for n in names)
    if idx != list(range(len(idx))):
        missing = sorted(set(range(max(idx) + 1)) - set(idx)) if idx else []
        raise PlyFormatError(f"{what} fields are not contiguous from 0 (missing indices {missing[:8]})")
    prefix = what + "_"
    return [f"{prefix}{i}" for i in range(len(idx))]


def _columns_to_cloud(cols: Dict[str, np.ndarray], n: int, sh_layout: str, nonfinite: str,
                      info: Dict[str, Any]) -> SplatCloud:
    names = list(cols)
    required = ["x", "y", "z", "opacity", "scale_0", "scale_1", "scale_2",
                "rot_0", "rot_1", "rot_2", "rot_3"]
    missing = [r for r in required if r not in cols]
    fdc = [nm for nm in names if _FDC_RE.match(nm)]
    frest = [nm for nm in names if _FREST_RE.match(nm)]
    if len(fdc) < 3:
        missing += [f"f_dc_{i}" for i in range(3) if f"f_dc_{i}" not in cols]
    if missing:
        raise PlyFormatError(f"vertex element is missing required fields: {', '.join(missing)}")
    fdc = _indexed(fdc, _FDC_RE, "f_dc")
    frest = _indexed(frest, _FREST_RE, "f_rest") if frest else []

    mat = getattr(cols, "mat", None)

    def stack(keys: List[str]) -> np.ndarray:
        """(n, len(keys)) C-contiguous float32 copy of the named columns, in one pass."""
        if not keys:
            return np.zeros((n, 0), np.float32)
        with np.errstate(over="ignore", invalid="ignore"):
            if mat is not None:
                return np.take(mat, [cols.index[k] for k in keys], axis=1).astype(np.float32, copy=False)
            return np.stack([cols[k] for k in keys], axis=1).astype(np.float32, copy=False)

    if len(fdc) == 3:
        layout = "standard"
        if len(frest) % 3:
            raise PlyFormatError(f"{len(frest)} f_rest fields is not a multiple of 3")
        k = len(frest) // 3
        # Channel-major on disk (f_rest_{c*K + j}); gather straight into (K, 3) order.
        sh_keys = fdc + [f"f_rest_{c * k + j}" for j in range(k) for c in range(3)]
    else:
        if frest:
            raise PlyFormatError(
                f"ambiguous SH layout: {len(fdc)} f_dc fields together with {len(frest)} f_rest fields")
        if len(fdc) % 3:
            raise PlyFormatError(f"FlashWorld layout: {len(fdc)} f_dc fields is not a multiple of 3")
        m = len(fdc) // 3
        k = m - 1
        if sh_layout == "channel_minor":  # f_dc_{3j + c}
            sh_keys = [f"f_dc_{3 * j + c}" for j in range(m) for c in range(3)]
        else:  # f_dc_{c*m + j}
            sh_keys = [f"f_dc_{c * m + j}" for j in range(m) for c in range(3)]
        layout = f"flashworld_{sh_layout}"
    info["sh_layout"] = layout

    # One gather of every core column into a fresh row-major (n, 3 + 3(K+1) + 8) matrix; the
    # fields are views of it (no further copies).
    core_keys = (["x", "y", "z"] + sh_keys + ["opacity", "scale_0", "scale_1", "scale_2",
                                              "rot_0", "rot_1", "rot_2", "rot_3"])
    big = stack(core_keys)
    s0 = 3 + 3 * (k + 1)
    means = big[:, 0:3]
    sh_dc = big[:, 3:6]
    sh_rest = big[:, 6:s0].reshape(n, k, 3) if k else None
    opacity = big[:, s0]
    log_scales = big[:, s0 + 1:s0 + 4]
    quats = big[:, s0 + 4:s0 + 8]

    normals = None
    used = set(required) | set(fdc) | set(frest)
    if all(k_ in cols for k_ in ("nx", "ny", "nz")):
        normals = stack(["nx", "ny", "nz"])
        used |= {"nx", "ny", "nz"}
        bad_n = ~np.isfinite(normals)
        info["n_normals_sanitised"] = int(bad_n.any(axis=1).sum())
        if bad_n.any():
            normals[bad_n] = 0.0
    extras = {}
    for name in names:
        if name not in used:
            v = cols[name]
            extras[name] = np.ascontiguousarray(v.astype(v.dtype.newbyteorder("=")))

    # Non-finite rows: a float32 row sum is non-finite whenever a value is; it may also overflow
    # for large finite values, so suspect rows are re-checked exactly.
    with np.errstate(over="ignore", invalid="ignore"):
        ok = np.isfinite(big.sum(axis=1))
    suspect = np.flatnonzero(~ok)
    if suspect.size:
        ok[suspect] = np.isfinite(big[suspect]).all(axis=1)
    n_bad = int(n - ok.sum())
    info["n_input"] = n
    info["n_dropped_nonfinite"] = 0
    cloud_kw = dict(means=means, sh_dc=sh_dc, opacity_logit=opacity, log_scales=log_scales,
                    quats_wxyz=quats, sh_rest=sh_rest, normals=normals, extras=extras, info=info)
    if n_bad:
        if nonfinite == "reject":
            first = int(np.flatnonzero(~ok)[0])
            raise PlyFormatError(
                f"{n_bad} of {n} Gaussians have NaN/inf values (first at row {first}); "
                "pass nonfinite='drop' to skip them")
        info["n_dropped_nonfinite"] = n_bad
        return SplatCloud(**cloud_kw).subset(ok)
    return SplatCloud(**cloud_kw)


def _load_source(src: Source) -> Tuple[memoryview, str]:
    if isinstance(src, (bytes, bytearray)):
        return memoryview(src), "<bytes>"
    if isinstance(src, memoryview):
        return src.cast("B") if src.format != "B" or src.ndim != 1 else src, "<memoryview>"
    if isinstance(src, (str, os.PathLike)):
        with open(src, "rb") as f:
            return memoryview(f.read()), os.fspath(src)
    read = getattr(src, "read", None)
    if callable(read):
        buf = read()
        if isinstance(buf, str):
            raise TypeError("read_ply needs a binary file object (opened with 'rb')")
        return memoryview(bytes(buf)), getattr(src, "name", "<file>") if isinstance(
            getattr(src, "name", None), str) else "<file>"
    raise TypeError(f"read_ply: expected bytes, a path or a binary file object, got {type(src).__name__}")


def read_ply(src: Source, *, sh_layout: SHLayout = "channel_minor", nonfinite: str = "reject",
             max_vertices: int = DEFAULT_MAX_VERTICES,
             max_header_bytes: int = DEFAULT_MAX_HEADER_BYTES) -> SplatCloud:
    """Read a 3DGS PLY (standard or FlashWorld all-``f_dc`` variant) into a :class:`SplatCloud`.

    Args:
        src: bytes-like, a filesystem path, or a binary file object (read to the end).
        sh_layout: coefficient order of the FlashWorld variant, ``"channel_minor"`` (default,
            FlashWorld's own) or ``"channel_major"``; ignored for standard files.
        nonfinite: ``"reject"`` (default) raises on any NaN/inf in the core fields; ``"drop"``
            removes those Gaussians and records the count in ``info["n_dropped_nonfinite"]``.
            Non-finite normals are always replaced by 0 (``info["n_normals_sanitised"]``);
            extras are kept verbatim.
        max_vertices: largest acceptable ``element vertex`` count.
        max_header_bytes: the header must end within this many bytes.

    Raises:
        PlyFormatError: for anything wrong with the data.
    """
    if nonfinite not in ("reject", "drop"):
        raise ValueError(f"nonfinite must be 'reject' or 'drop', got {nonfinite!r}")
    if sh_layout not in _SH_LAYOUTS:
        raise ValueError(f"sh_layout must be one of {_SH_LAYOUTS}, got {sh_layout!r}")
    data, origin = _load_source(src)
    try:
        hdr = _parse_header(data, max_header_bytes)
        vertex = [e for e in hdr.elements if e.name == "vertex"]
        if not vertex:
            raise PlyFormatError("no 'vertex' element in the header")
        if vertex[0].count > max_vertices:
            raise PlyFormatError(
                f"element 'vertex' count {vertex[0].count} exceeds the limit {max_vertices}")
        if hdr.fmt == "ascii":
            cols = _read_ascii(data, hdr, max_vertices)
        else:
            cols = _read_binary(data, hdr, max_vertices)
        info = {
            "source": origin,
            "format": hdr.fmt,
            "comments": hdr.comments,
            "elements": [(e.name, e.count) for e in hdr.elements],
        }
        return _columns_to_cloud(cols, vertex[0].count, sh_layout, nonfinite, info)
    except PlyFormatError:
        raise
    except (ValueError, IndexError, KeyError, TypeError, OverflowError, MemoryError,
            UnicodeError) as exc:  # safety net: should be unreachable
        raise PlyFormatError(f"internal: unreadable PLY data ({type(exc).__name__}: {exc})") from exc


# --------------------------------------------------------------------------- writer


def _layout_columns(cloud: SplatCloud, flashworld_layout: bool,
                    sh_layout: str) -> Tuple[List[str], np.ndarray]:
    n = len(cloud)
    normals = cloud.normals if cloud.normals is not None else np.zeros((n, 3), np.float32)
    rest = cloud.sh_rest if cloud.sh_rest is not None else np.zeros((n, 0, 3), np.float32)
    k = rest.shape[1]
    names = ["x", "y", "z", "nx", "ny", "nz"]
    if flashworld_layout:
        if k > 8:
            raise ValueError(
                f"flashworld_layout stores SH degree <= 2 (27 f_dc fields); this cloud has K={k} "
                "higher coefficients; drop the extra ones explicitly (sh_rest[:, :8])")
        sh = np.concatenate([cloud.sh_dc[:, None, :], rest, np.zeros((n, 8 - k, 3), np.float32)], axis=1)
        flat = sh.reshape(n, 27) if sh_layout == "channel_minor" else sh.transpose(0, 2, 1).reshape(n, 27)
        names += [f"f_dc_{i}" for i in range(27)]
        sh_cols = flat
    else:
        names += ["f_dc_0", "f_dc_1", "f_dc_2"] + [f"f_rest_{i}" for i in range(3 * k)]
        sh_cols = np.concatenate([cloud.sh_dc, rest.transpose(0, 2, 1).reshape(n, 3 * k)], axis=1)
    names += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    mat = np.concatenate([cloud.means, normals, sh_cols, cloud.opacity_logit[:, None],
                          cloud.log_scales, cloud.quats_wxyz], axis=1).astype("<f4", copy=False)
    return names, mat


def _encode(cloud: SplatCloud, flashworld_layout: bool, sh_layout: str,
            comments: Optional[List[str]]) -> Tuple[bytes, Any]:
    if not isinstance(cloud, SplatCloud):
        raise TypeError(f"write_ply needs a SplatCloud, got {type(cloud).__name__}")
    if sh_layout not in _SH_LAYOUTS:
        raise ValueError(f"sh_layout must be one of {_SH_LAYOUTS}, got {sh_layout!r}")
    names, mat = _layout_columns(cloud, flashworld_layout, sh_layout)
    extras = {k: v for k, v in cloud.extras.items()}
    clash = set(extras) & set(names)
    if clash:
        raise ValueError(f"extra properties clash with standard fields: {sorted(clash)}")
    lines = ["ply", "format binary_little_endian 1.0"]
    for c in comments or []:
        if "\n" in c or "\r" in c:
            raise ValueError("PLY comments may not contain line breaks")
        lines.append(f"comment {c}")
    lines.append(f"element vertex {len(cloud)}")
    lines += [f"property float {nm}" for nm in names]
    ext_types = []
    for k, v in extras.items():
        t = _NP_TO_PLY.get(v.dtype.newbyteorder("=") if v.dtype.byteorder not in ("=", "|") else v.dtype)
        if t is None:
            t, v = "float", v.astype(np.float32)
            extras[k] = v
        ext_types.append(t)
        lines.append(f"property {t} {k}")
    lines.append("end_header")
    header = ("\n".join(lines) + "\n").encode("ascii")
    if not extras:
        return header, np.ascontiguousarray(mat)
    dt = np.dtype([(nm, "<f4") for nm in names]
                  + [(k, "<" + _PLY_TYPES[t]) for k, t in zip(extras, ext_types)])
    rec = np.empty(len(cloud), dtype=dt)
    for i, nm in enumerate(names):
        rec[nm] = mat[:, i]
    for k in extras:
        rec[k] = extras[k]
    return header, rec


def write_ply(path_or_file: Union[str, "os.PathLike[str]", BinaryIO], cloud: SplatCloud,
              flashworld_layout: bool = False, *, sh_layout: SHLayout = "channel_minor",
              comments: Optional[List[str]] = None) -> None:
    """Write ``cloud`` as binary little-endian 3DGS PLY.

    Field order: x y z nx ny nz f_dc_0..2 f_rest_* opacity scale_0..2 rot_0..3, then extras.
    Normals are zeros when ``cloud.normals`` is None. With ``flashworld_layout=True`` the SH
    coefficients are written as 27 ``f_dc_*`` fields (degree 2, zero-padded; ``sh_layout`` order)
    and no ``f_rest_*``. Values are written as they are (NaN included): validate before writing.
    """
    header, body = _encode(cloud, flashworld_layout, sh_layout, comments)
    if isinstance(path_or_file, (str, os.PathLike)):
        with open(path_or_file, "wb") as f:
            f.write(header)
            body.tofile(f)
        return
    write = getattr(path_or_file, "write", None)
    if not callable(write):
        raise TypeError(f"write_ply: expected a path or a binary file object, got "
                        f"{type(path_or_file).__name__}")
    write(header)
    write(memoryview(body.reshape(-1).view(np.uint8)))


def to_ply_bytes(cloud: SplatCloud, flashworld_layout: bool = False, **kw: Any) -> bytes:
    """The bytes :func:`write_ply` would write."""
    buf = io.BytesIO()
    write_ply(buf, cloud, flashworld_layout, **kw)
    return buf.getvalue()


# --------------------------------------------------------------------------- bench


def _random_cloud(n: int, k: int, seed: int = 0) -> SplatCloud:
    rng = np.random.default_rng(seed)
    f = np.float32
    return SplatCloud(
        means=rng.normal(size=(n, 3)).astype(f), sh_dc=rng.normal(size=(n, 3)).astype(f),
        sh_rest=rng.normal(scale=0.1, size=(n, k, 3)).astype(f) if k else None,
        opacity_logit=rng.normal(size=n).astype(f), log_scales=rng.normal(-4, 1, size=(n, 3)).astype(f),
        quats_wxyz=rng.normal(size=(n, 4)).astype(f))


def _timeit(fn, repeats: int) -> Tuple[float, float]:
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    ts.sort()
    p90 = ts[min(len(ts) - 1, int(round(0.9 * (len(ts) - 1))))]
    return statistics.median(ts), p90


def bench_ply(n: int = 200_000, repeats: int = 5) -> List[Dict[str, Any]]:
    """Time write/read of an n-Gaussian binary file (standard SH degree 3, and FlashWorld 27-f_dc).

    Returns rows {name, median_s, p90_s, notes}. Files go to a temporary directory; reads include
    opening the file and all validation (header checks, non-finite scan).
    """
    rows: List[Dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as td:
        for label, k, fw in (("standard_deg3", 15, False), ("flashworld_27dc", 8, True)):
            cloud = _random_cloud(n, k)
            path = os.path.join(td, f"{label}.ply")
            med, p90 = _timeit(lambda: write_ply(path, cloud, flashworld_layout=fw), repeats)
            size = os.path.getsize(path)
            rows.append({"name": f"write_ply_{label}_{n}", "median_s": med, "p90_s": p90,
                         "notes": f"{size / 1e6:.1f} MB file, {repeats} repeats"})
            med, p90 = _timeit(lambda: read_ply(path), repeats)
            rows.append({"name": f"read_ply_{label}_{n}", "median_s": med, "p90_s": p90,
                         "notes": f"{size / 1e6:.1f} MB file, {repeats} repeats, full validation"})
            blob = to_ply_bytes(cloud, fw)
            med, p90 = _timeit(lambda: read_ply(blob), repeats)
            rows.append({"name": f"read_ply_bytes_{label}_{n}", "median_s": med, "p90_s": p90,
                         "notes": "from in-memory bytes (no disk)"})
    return rows


if __name__ == "__main__":  # pragma: no cover
    for row in bench_ply():
        print(f"{row['name']:40s} median {row['median_s'] * 1e3:8.1f} ms  p90 "
              f"{row['p90_s'] * 1e3:8.1f} ms  {row['notes']}")
