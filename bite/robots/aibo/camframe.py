"""Tekkotsu's camera frames on the wire (RawCam, SegCam): encode and decode, byte for byte.

Little-endian LoadSave primitives; a *LS-string* is a u32 length, the bytes and a NUL. A frame is
the ``TekkotsuImage`` header (encoding, compression, width, height, timestamp, frame number), then
blocks, each an ``FbkImage`` header (width, height, layer, channel) and a typed body: ``RawImage``
(plane bytes), ``JPEGColor`` (u32 length + a JFIF whose components are the camera's Y, U, V),
``RLEImage`` (u32 runs, then 5-byte {colour, x, width} runs; every row ends with a run reaching the
width) or ``SegColorImage`` (index bytes), the last two followed by the colour table (u32 count,
RGB triples). Other streams send ``CloseConnection`` and ``#POS`` sensor strings as bare LS-strings.
"""

from __future__ import annotations

import io
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from PIL import Image

from ...errors import BiteError

__all__ = [
    "CLOSE",
    "Frame",
    "FrameError",
    "FrameIncomplete",
    "decode_frame",
    "encode_jpeg",
    "encode_rawcam_jpeg",
    "encode_rawcam_planes",
    "encode_segcam",
    "ls_string",
    "rle_runs",
]


class FrameError(BiteError):
    """Bytes that are not a well-formed camera frame."""


class FrameIncomplete(FrameError):
    """The frame goes on past the bytes given (on TCP: wait for more)."""


def ls_string(text: str) -> bytes:
    """A LoadSave string: u32 length, the bytes, a NUL."""
    raw = text.encode("latin-1")
    return struct.pack("<I", len(raw)) + raw + b"\0"


CLOSE = ls_string("CloseConnection")


def _header(encoding: int, compression: int, w: int, h: int, ts: int, frame: int) -> bytes:
    return ls_string("TekkotsuImage") + struct.pack(
        "<iiIIII", encoding, compression, w, h, ts & 0xFFFFFFFF, frame & 0xFFFFFFFF
    )


def _block(w: int, h: int, layer: int, chan: int, kind: str) -> bytes:
    return ls_string("FbkImage") + struct.pack("<IIII", w, h, layer, chan) + ls_string(kind)


def _table(colors: Sequence[tuple[int, int, int]]) -> bytes:
    return struct.pack("<I", len(colors)) + b"".join(bytes(c) for c in colors)


def rle_runs(image: np.ndarray) -> list[tuple[int, int, int]]:
    """CMVision's runs of an index image: colour-0 runs left out unless they end their row."""
    h, w = image.shape
    change = np.ones((h, w), bool)
    change[:, 1:] = image[:, 1:] != image[:, :-1]  # a run starts at column 0 and wherever the colour changes
    rows, starts = np.nonzero(change)
    ends = np.empty_like(starts)
    ends[:-1] = starts[1:]
    last = np.ones(len(starts), bool)
    last[:-1] = rows[1:] != rows[:-1]
    ends[last] = w
    colors = image[rows, starts]
    keep = (colors != 0) | last
    return list(zip(colors[keep].tolist(), starts[keep].tolist(), (ends[keep] - starts[keep]).tolist(), strict=True))


def encode_segcam(
    image: np.ndarray,
    colors: Sequence[tuple[int, int, int]],
    *,
    layer: int,
    ts: int,
    frame: int,
    rle: bool = True,
    channel: int = 0,
) -> bytes:
    """A SegCam frame of ``image`` (uint8 colour indices, rows x columns)."""
    h, w = image.shape
    head = _header(1, 1, w, h, ts, frame)  # SegCam always says encoding 1, compression 1
    if rle:
        runs = rle_runs(image)
        body = struct.pack("<I", len(runs)) + b"".join(struct.pack("<Bhh", c, x, n) for c, x, n in runs)
        return head + _block(w, h, layer, channel, "RLEImage") + body + _table(colors)
    return head + _block(w, h, layer, channel, "SegColorImage") + image.astype(np.uint8).tobytes() + _table(colors)


def encode_jpeg(yuv: np.ndarray, quality: int = 85) -> bytes:
    """A baseline 4:2:0 JFIF whose components are the given Y, U, V planes (no colour conversion)."""
    h, w, _ = yuv.shape
    img = Image.frombytes("YCbCr", (w, h), np.ascontiguousarray(yuv, np.uint8).tobytes())
    out = io.BytesIO()
    img.save(out, "JPEG", quality=quality, subsampling=2)
    return out.getvalue()


def encode_rawcam_jpeg(yuv: np.ndarray, *, layer: int, ts: int, frame: int, quality: int = 85) -> bytes:
    """A RawCam colour frame with JPEG compression (Tekkotsu's default): one ``JPEGColor`` block."""
    h, w, _ = yuv.shape
    jpeg = encode_jpeg(yuv, quality)
    return _header(0, 1, w, h, ts, frame) + _block(w, h, layer, 0, "JPEGColor") + struct.pack("<I", len(jpeg)) + jpeg


def encode_rawcam_planes(
    y: np.ndarray, u: np.ndarray, v: np.ndarray, *, y_layer: int, uv_layer: int, ts: int, frame: int
) -> bytes:
    """A RawCam colour frame without compression: Y, U, V ``RawImage`` blocks (chroma may be smaller)."""
    h, w = y.shape
    out = [_header(0, 0, w, h, ts, frame)]
    for chan, (plane, layer) in enumerate(((y, y_layer), (u, uv_layer), (v, uv_layer))):
        ph, pw = plane.shape
        out.append(_block(pw, ph, layer, chan, "RawImage") + plane.astype(np.uint8).tobytes())
    return b"".join(out)


@dataclass
class Frame:
    """A decoded frame: colour indices (SegCam) or Y/U/V planes at the header's size (RawCam)."""

    width: int
    height: int
    timestamp: int
    number: int
    layer: int = 0
    indices: np.ndarray | None = None  # rows x columns, uint8
    yuv: np.ndarray | None = None  # rows x columns x 3, uint8
    colors: list[tuple[int, int, int]] = field(default_factory=list)
    jpeg: bool = False
    text: str | None = None  # a bare string instead of an image: CloseConnection, #POS…


class _Reader:
    def __init__(self, data: bytes | bytearray | memoryview) -> None:
        self.data = memoryview(data)
        self.pos = 0

    def take(self, n: int) -> memoryview:
        if n < 0 or self.pos + n > len(self.data):
            raise FrameIncomplete(f"truncated frame (need {n} bytes at {self.pos}, have {len(self.data) - self.pos})")
        out = self.data[self.pos : self.pos + n]
        self.pos += n
        return out

    def ints(self, fmt: str) -> tuple[int, ...]:
        return struct.unpack(fmt, self.take(struct.calcsize(fmt)))

    def string(self) -> str:
        (n,) = self.ints("<I")
        if n > 100_000:
            raise FrameError(f"implausible string length {n}")
        text = bytes(self.take(n)).decode("latin-1")
        if bytes(self.take(1)) != b"\0":
            raise FrameError("string not terminated")
        return text

    def table(self) -> list[tuple[int, int, int]]:
        (n,) = self.ints("<I")
        if n > 256:
            raise FrameError(f"implausible colour count {n}")
        raw = bytes(self.take(3 * n))
        return [(raw[3 * i], raw[3 * i + 1], raw[3 * i + 2]) for i in range(n)]


def decode_frame(data: bytes | bytearray | memoryview) -> tuple[Frame, int]:
    """Decode the frame (or bare string) at the start of ``data``; return it and the bytes used."""
    rd = _Reader(data)
    kind = rd.string()
    if kind != "TekkotsuImage":
        return Frame(0, 0, 0, 0, text=kind), rd.pos
    encoding, _compression, w, h, ts, number = rd.ints("<iiIIII")
    if not (0 < w <= 4096 and 0 < h <= 4096):
        raise FrameError(f"implausible frame size {w}x{h}")
    frame = Frame(w, h, ts, number)
    planes: dict[int, np.ndarray] = {}
    blocks = 3 if encoding == 0 else 1
    while blocks > 0:
        if rd.string() != "FbkImage":
            raise FrameError("expected an FbkImage block")
        bw, bh, layer, chan = rd.ints("<IIII")
        body = rd.string()
        if body == "blank":
            planes[0] = np.full((h, w), 0x80, np.uint8)
            blocks -= 1
            continue
        if bw > w or bh > h or bw == 0 or bh == 0:
            raise FrameError(f"block {bw}x{bh} does not fit the frame {w}x{h}")
        frame.layer = max(frame.layer, layer)
        if body == "RLEImage":
            frame.indices = _rle(rd, bw, bh)
            frame.colors = rd.table()
        elif body == "SegColorImage":
            frame.indices = np.frombuffer(bytes(rd.take(bw * bh)), np.uint8).reshape(bh, bw)
            frame.colors = rd.table()
        elif body == "RawImage":
            plane = np.frombuffer(bytes(rd.take(bw * bh)), np.uint8).reshape(bh, bw)
            planes[chan if encoding == 0 else 0] = plane
        elif body == "JPEGColor":
            (n,) = rd.ints("<I")
            frame.yuv = _jpeg(bytes(rd.take(n)), bw, bh)
            frame.jpeg = True
            blocks -= 2  # one JPEGColor block carries all three planes
        else:
            raise FrameError(f"unknown block type {body!r}")
        blocks -= 1
    if planes and frame.yuv is None:
        full = [np.kron(p, np.ones((h // p.shape[0], w // p.shape[1]), np.uint8)) for _, p in sorted(planes.items())]
        frame.yuv = np.stack(full * 3 if len(full) == 1 else full, axis=-1)
    return frame, rd.pos


def _rle(rd: _Reader, w: int, h: int) -> np.ndarray:
    """Runs to an index image, with the Java reader's checks (x never backwards, never past the row)."""
    (n,) = rd.ints("<I")
    if n > w * h:
        raise FrameError(f"implausible run count {n}")
    raw = bytes(rd.take(5 * n))
    image = np.zeros((h, w), np.uint8)
    row = col = 0
    for c, x, width in struct.iter_unpack("<Bhh", raw):
        if row >= h or x < col or width < 0 or x + width > w:
            raise FrameError(f"bad run (colour {c}, x {x}, width {width}) at row {row}, column {col}")
        image[row, x : x + width] = c
        col = x + width
        if col == w:
            row, col = row + 1, 0
    if row != h:
        raise FrameError(f"runs cover {row} of {h} rows")
    return image


def _jpeg(data: bytes, w: int, h: int) -> np.ndarray:
    """The JPEG's raw Y, Cb, Cr samples (not converted to RGB: they are the camera's Y, U, V)."""
    try:
        img = Image.open(io.BytesIO(data))
        img.draft("YCbCr", img.size)
        img.load()
    except (OSError, SyntaxError, ValueError) as exc:
        raise FrameError(f"bad JPEG: {exc}") from None
    if img.size != (w, h) or img.mode != "YCbCr":
        raise FrameError(f"JPEG is {img.size[0]}x{img.size[1]} {img.mode}, block says {w}x{h}")
    return np.asarray(img)
