"""Image codecs of the model services' JSON bodies (world model, segmenter).

PNG / JPEG images travel as ``data:image/png;base64,...`` URLs (or bare base64), depth as a
16-bit PNG in millimetres ("png16"). Decoding is defensive: the size is read from the PNG IHDR /
JPEG SOF before any pixel is decoded (no decompression bombs), base64 is validated strictly, and
every refusal is a :class:`RequestError` with an HTTP status (422) and a message for the client.
Only numpy here; cv2 is imported when an image is (de)coded.
"""

import base64
import binascii
import re
import struct

import numpy as np


class RequestError(ValueError):
    """A request the service refuses: ``status`` (400 / 422) and a message for the client."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = int(status)


def png_or_jpeg_size(blob: bytes) -> tuple[str, int, int]:
    """(format, width, height) read from a PNG IHDR or a JPEG SOF marker without decoding."""
    if blob[:8] == b"\x89PNG\r\n\x1a\n":
        if len(blob) < 24 or blob[12:16] != b"IHDR":
            raise RequestError(422, "PNG without an IHDR chunk")
        w, h = struct.unpack(">II", blob[16:24])
        return "png", w, h
    if blob[:3] == b"\xff\xd8\xff":
        i, n = 2, len(blob)
        for _ in range(4096):  # bounded marker walk
            while i < n and blob[i] != 0xFF:
                i += 1
            while i < n and blob[i] == 0xFF:
                i += 1
            if i + 3 > n:
                break
            marker = blob[i]
            i += 1
            if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
                continue
            seg = struct.unpack(">H", blob[i:i + 2])[0]
            if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
                if i + 7 > n:
                    break
                h, w = struct.unpack(">HH", blob[i + 3:i + 7])
                return "jpeg", w, h
            i += seg
        raise RequestError(422, "JPEG without a frame header (SOF)")
    raise RequestError(422, "image is neither PNG nor JPEG")


_DATA_URL = re.compile(r"^data:image/(png|jpeg|jpg);base64,", re.ASCII)


def b64decode(text: str | bytes, what: str) -> bytes:
    """Strict base64; RequestError(422) naming ``what`` otherwise."""
    try:
        if isinstance(text, str):
            text = text.encode("ascii")  # UnicodeEncodeError is a ValueError
        try:
            return binascii.a2b_base64(text, strict_mode=True)  # Python >= 3.11: one validating pass
        except TypeError:  # pragma: no cover - Python 3.10
            return base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError) as e:
        raise RequestError(422, f"{what} is not valid base64 ({e})") from None


def decode_image(prompt: str, max_side: int, what: str = "image") -> np.ndarray:
    """RGB uint8 (H, W, 3) from a PNG / JPEG data URL or bare base64 (no file paths)."""
    m = _DATA_URL.match(prompt)
    if m:
        payload = prompt[m.end():]
    elif prompt.startswith("data:"):
        raise RequestError(422, f"{what}: only data:image/png;base64 and data:image/jpeg;base64 URLs "
                                "are accepted")
    else:
        payload = prompt  # bare base64 (FlashWorld accepts it; file paths are refused)
    blob = b64decode(payload, what)
    fmt, w, h = png_or_jpeg_size(blob)
    if not (1 <= w <= max_side and 1 <= h <= max_side):
        raise RequestError(422, f"{what}: {fmt} of {w} x {h} pixels exceeds {max_side} per side")
    import cv2

    img = cv2.imdecode(np.frombuffer(blob, np.uint8), cv2.IMREAD_COLOR)
    if img is None or img.ndim != 3 or img.shape[:2] != (h, w) or img.shape[2] != 3:
        raise RequestError(422, f"{what}: undecodable {fmt} image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)  # (much faster than a negative-stride copy)


def decode_png(blob: bytes, shape: tuple[int, int] | None, dtype, what: str) -> np.ndarray:
    """A single-channel PNG of ``dtype`` (np.uint8 / np.uint16) and, if given, ``shape`` (h, w)."""
    fmt, pw, ph = png_or_jpeg_size(blob)
    if fmt != "png" or (shape is not None and (ph, pw) != tuple(shape)):
        want = f"a {shape[1]} x {shape[0]} PNG" if shape is not None else "a PNG"
        raise RequestError(422, f"{what}: must be {want}, got {fmt} {pw} x {ph}")
    import cv2

    img = cv2.imdecode(np.frombuffer(blob, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.dtype != np.dtype(dtype) or img.shape != (ph, pw):
        raise RequestError(422, f"{what}: not a single-channel {np.dtype(dtype).itemsize * 8}-bit PNG "
                                f"of shape [{ph}, {pw}]")
    return img


def encode_png(img: np.ndarray) -> bytes:
    """PNG bytes, fast settings (compression 1, no row filter)."""
    import cv2

    params = [cv2.IMWRITE_PNG_COMPRESSION, 1]
    if hasattr(cv2, "IMWRITE_PNG_FILTER"):  # no per-row filter search: ~5x faster, ~25 % larger
        params += [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]
    ok, buf = cv2.imencode(".png", img, params)
    if not ok:
        raise ValueError("PNG encoding failed")
    return buf.tobytes()


def encode_image_data_url(rgb: np.ndarray, image_format: str = "png", jpeg_quality: int = 95) -> bytes:
    """ASCII bytes ``data:image/png;base64,...`` (or jpeg) of an RGB uint8 (H, W, 3) image."""
    import cv2

    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"rgb must be (H, W, 3), got {rgb.shape}")
    bgr = cv2.cvtColor(np.ascontiguousarray(rgb, np.uint8), cv2.COLOR_RGB2BGR)
    if image_format == "png":
        return b"data:image/png;base64," + base64.b64encode(encode_png(bgr))
    if image_format == "jpeg":
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        if not ok:
            raise ValueError("JPEG encoding failed")
        return b"data:image/jpeg;base64," + base64.b64encode(buf.tobytes())
    raise ValueError(f"image_format must be 'png' or 'jpeg', got {image_format!r}")


def depth_to_png16_mm(depth: np.ndarray) -> np.ndarray:
    """Depth in metres -> uint16 millimetres (invalid / non-finite -> 0, clipped at 65.535 m)."""
    d = np.asarray(depth, np.float32)
    d = np.where(np.isfinite(d) & (d > 0), d, 0.0)
    return np.clip(np.rint(d / 0.001), 0, 65535).astype(np.uint16)
