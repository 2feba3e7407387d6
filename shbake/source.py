"""Opening an environment map: one way for every command.

:func:`open_envmap` reads a map file (or six ``{face}`` files) as the
:class:`~shbake.settings.ReadOptions` say, settles its layout (requested,
declared by the ``envmap`` attribute, or detected from the aspect ratio, then
shape-checked), scans it once (peak, minimum, negative and non-finite counts)
and applies the :class:`~shbake.settings.PixelPolicy`.  A map whose whole
decode would exceed half the memory limit is not decoded: :func:`traverse`
then reads it a block of rows at a time, scans and fixes each block, and hands
it to a per-block kernel — the one traversal that the streamed projection and
the preview panel share (the shape of Filament's ``CubemapUtils::process``:
one traversal, per-row kernels).

This module reads pixels and knows layouts; it knows no SH.
"""

from __future__ import annotations

import math
import threading
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from shbake.conventions import LAYOUTS, face_files
from shbake.core import layouts
from shbake.errors import InputError, NumericalError, UsageError
from shbake.io.images import (
    BackgroundSha256,
    ImageData,
    ImageReader,
    file_sha256,
    open_image,
    read_image,
)
from shbake.settings import PixelPolicy, ReadOptions

__all__ = [
    "EnvMap",
    "open_envmap",
    "traverse",
    "row_blocks",
    "resolve_layout",
    "fits",
    "apply_policy",
]


@dataclass
class EnvMap:
    """An opened environment map.

    ``header`` holds what the file says (size, channels, pixel type,
    chromaticities, file size); ``planes`` the decoded channel planes with the
    pixel policy applied — ``(H, W)`` for single images, ``(6, s, s)`` for six
    face files — or ``None`` while the map is not decoded (:attr:`streamed`
    maps never are: :func:`traverse` reads them).  ``stats`` are those of
    ``project``'s summary (texels, max/min value, negative and non-finite
    counts), known once the map is decoded or traversed.
    """

    path: str
    layout: str
    header: ImageReader | ImageData
    read: ReadOptions
    pixels: PixelPolicy
    planes: list[np.ndarray] | None = None
    stats: dict | None = None
    streamed: bool = False
    _sha: BackgroundSha256 | str | None = None

    @property
    def width(self) -> int:
        return int(self.header.width)

    @property
    def height(self) -> int:
        return int(self.header.height)

    @property
    def channels(self) -> list[str]:
        return list(self.header.channels)

    @property
    def chromaticities(self):
        return self.header.chromaticities

    @property
    def pixel_type(self) -> str:
        return self.header.pixel_type

    @property
    def file_size(self) -> int:
        return int(self.header.file_size)

    def sha256(self) -> str:
        """SHA-256 of the file's bytes (of the six files, concatenated, for faces)."""
        if isinstance(self._sha, BackgroundSha256):
            self._sha = self._sha.result()
        if self._sha is None:
            self._sha = file_sha256(self.path)
        return self._sha

    def load(self) -> EnvMap:
        """Decode the map (unless streamed or decoded already); apply the pixel policy."""
        if self.planes is None and not self.streamed:
            with self.header as r:
                img = r.read_all()
            self.header = img
            self.planes, self.stats = apply_policy(img.planes, self.path, self.pixels)
        return self

    def image(self) -> ImageData:
        """The decoded map as :class:`~shbake.io.images.ImageData` (planes with the policy)."""
        self.load()
        h = self.header
        return ImageData(
            path=self.path,
            planes=self.planes,
            channels=list(h.channels),
            pixel_type=h.pixel_type,
            envmap=getattr(h, "envmap", None),
            chromaticities=h.chromaticities,
            file_size=int(h.file_size),
        )

    def close(self) -> None:
        if isinstance(self.header, ImageReader):
            self.header.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def open_envmap(
    path: str,
    read: ReadOptions | None = None,
    pixels: PixelPolicy | None = None,
    *,
    decode: bool = True,
    layout_if_fits: str | None = None,
    recorded_size: tuple[int, int] | None = None,
    level: int | None = None,
    stream: bool | None = None,
    hash_now: bool = True,
) -> EnvMap:
    """Open an environment map as ``read`` says and apply ``pixels`` (see the module docstring).

    Parameters
    ----------
    path : str
        An image file, or a pattern with ``{face}`` for six face files
        (:func:`~shbake.conventions.face_files`, OpenGL orientation).
    read, pixels : optional
        Read options and pixel policy (defaults: detected layout, error on
        NaN/Inf, keep negatives).
    decode : bool
        Decode now (default).  With ``False`` only the header is read and the
        hash starts in the background; :meth:`EnvMap.load` decodes later.
    layout_if_fits : str, optional
        A layout to use when ``read.layout`` is unset and the image's shape
        fits it (e.g. the layout a coeffs.json recorded), else detection.
    recorded_size : (width, height), optional
        The size the coeffs.json recorded with ``layout_if_fits``: an image of
        that size is read in that layout even if its shape alone would not
        tell (a 1200×500 map projected as lat-long is verified as one).
    level : int, optional
        Read this resolution level instead of ``read.level``.
    stream : bool, optional
        Force (``True``) or forbid (``False``) block-by-block reading; by
        default a map is streamed when its whole decode would take more than
        half of ``read.memory_limit``.
    hash_now : bool
        Start hashing the file in the background (default); else
        :meth:`EnvMap.sha256` hashes it when asked.

    Raises
    ------
    InputError, UsageError, NumericalError
        One line naming the file: unreadable or mis-shaped maps, options that
        do not apply, NaN/Inf texels under ``nonfinite="error"``.
    """
    read = read or ReadOptions()
    pixels = pixels or PixelPolicy()
    level = read.level if level is None else level
    kw = {"layer": read.layer, "part": read.part, "max_pixels": read.max_pixels}
    if "{face}" in path:
        if read.layout not in (None, "faces"):
            raise UsageError(f"{path}: a {{face}} pattern is read as six faces, not {read.layout}")
        if level:
            raise UsageError(f"{path}: --level does not apply to six face files")
        img, planes, sha = _read_faces(path, **kw)
        env = EnvMap(path, "faces", img, read, pixels, _sha=sha)
        env.planes, env.stats = apply_policy(planes, path, pixels)
        return env
    reader = open_image(path, level=level, **kw)  # header only: nothing decoded yet
    try:
        _check_ldr(path, reader, pixels)
        layout = read.layout
        if layout is None and layout_if_fits in LAYOUTS and layout_if_fits != "faces":
            same = recorded_size == (reader.width, reader.height)  # the map it was projected as
            if same or fits(layout_if_fits, reader.width, reader.height):
                layout = layout_if_fits
        layout = resolve_layout(path, reader.width, reader.height, reader.envmap, layout)
    except BaseException:
        reader.close()
        raise
    env = EnvMap(
        path, layout, reader, read, pixels, _sha=BackgroundSha256(path) if hash_now else None
    )
    env.streamed = reader.whole_bytes > read.memory_limit // 2 if stream is None else stream
    return env.load() if decode else env


def resolve_layout(
    path: str, width: int, height: int, envmap: str | None, layout: str | None = None
) -> str:
    """The layout of a single-image map: ``layout`` if given, else detected; shape-checked.

    The lat-long mapping is defined for any ``W × H`` (cell-centred, exact
    texel solid angles), so a map the user (``--layout latlong``) or the file
    (``envmap=latlong``) declares lat-long, or one within 1% of 2:1 (a crop or
    a resize), is projected on its own grid, with a warning naming its aspect.
    Other shapes are refused, naming the way out.
    """
    if width < 1 or height < 1:
        raise InputError(f"{path}: empty image ({width}×{height} pixels)")
    declared = layout == layouts.LATLONG or (
        layout is None and envmap is not None and "latlong" in str(envmap).lower()
    )
    if layout is None:
        try:
            layout = layouts.detect_layout(width, height, envmap)
        except ValueError as e:
            if envmap is None and _near_two_to_one(width, height):
                layout = layouts.LATLONG
            else:
                raise InputError(
                    f"{path}: {e}; --layout latlong reads any W×H as a lat-long map"
                ) from None
    elif layout == "faces":
        raise UsageError(f"{path}: --layout faces needs a pattern with {{face}} in it")
    elif layout not in LAYOUTS:
        raise UsageError(f"unknown layout {layout!r} (one of {', '.join(LAYOUTS)})")
    if layout == layouts.LATLONG and width != 2 * height:
        if not (declared or _near_two_to_one(width, height)):
            _check_shape(path, layout, width, height)
        why = "declared lat-long" if declared else "within 1% of 2:1"
        warnings.warn(
            f"{path}: a {width}×{height} lat-long map is not 2:1 (aspect {width / height:.4g}:1, "
            f"{why}); projected on its own grid, each texel by its exact solid angle",
            stacklevel=3,
        )
        return layout
    _check_shape(path, layout, width, height)
    return layout


def _near_two_to_one(width: int, height: int) -> bool:
    """Aspect within 1% of 2:1 (and at least 2 rows): a cropped or resized lat-long map."""
    return height >= 2 and abs(width / (2.0 * height) - 1.0) <= 0.01


def fits(layout: str, width: int, height: int) -> bool:
    """Whether a ``width × height`` image has the shape of a single-image ``layout``."""
    return {
        layouts.LATLONG: width == 2 * height,
        "cube-strip": height == 6 * width,
        "cross-h": 3 * width == 4 * height and width % 4 == 0,
        "cross-v": 4 * width == 3 * height and width % 3 == 0,
    }.get(layout, False)


def _check_shape(path: str, layout: str, width: int, height: int) -> None:
    if not fits(layout, width, height):
        want = {
            layouts.LATLONG: "2:1",
            "cube-strip": "1:6 (height 6 × width)",
            "cross-h": "4:3",
            "cross-v": "3:4",
        }[layout]
        raise InputError(f"{path}: a {width}×{height} image is not a {layout} map (needs {want})")


def _read_faces(pattern: str, **kw) -> tuple[ImageData, list[np.ndarray], str]:
    """Six face files of a ``{face}`` pattern: the first's header, planes ``(6, s, s)``, hashes."""
    imgs = [read_image(p, **kw) for p in face_files(pattern)]
    first = imgs[0]
    for im in imgs[1:]:
        if (im.width, im.height) != (first.width, first.height) or im.channels != first.channels:
            raise InputError(
                f"{im.path}: face size or channels differ from {first.path} "
                f"({im.width}×{im.height} {','.join(im.channels)} vs "
                f"{first.width}×{first.height} {','.join(first.channels)})"
            )
    if first.width != first.height:
        raise InputError(
            f"{first.path}: cube faces must be square, got {first.width}×{first.height}"
        )
    planes = [np.stack([im.planes[c] for im in imgs]) for c in range(len(first.channels))]
    first.file_size = sum(im.file_size for im in imgs)
    sha = "".join(file_sha256(im.path) for im in imgs)
    return first, planes, sha


class LDRWarning(UserWarning):
    """An 8-bit image was read as an environment map: it is not HDR."""


def _check_ldr(path: str, reader, policy: PixelPolicy) -> None:
    """Refuse (``ldr="error"``) or warn once about an integer (LDR) image."""
    if reader.pixel_type != "uint" or not reader.bit_depth:  # EXR UINT is linear counts
        return
    tf = reader.transfer or "linear"
    article = "an" if str(reader.bit_depth).startswith(("8", "18")) else "a"
    what = f"{article} {reader.bit_depth}-bit image ({tf} encoded)"
    if policy.ldr == "error":
        raise InputError(f"{path}: {what} is not an HDR environment map (--ldr decode reads it)")
    warnings.warn(
        f"{path}: {what} is not HDR: decoded to linear radiance, but every highlight is clipped "
        "at 1 (a sun is thousands of times brighter), so the irradiance is too low and too "
        "flat; use an EXR or .hdr if there is one (--ldr error refuses such files)",
        LDRWarning,
        stacklevel=3,
    )


def row_blocks(env: EnvMap):
    """``(first row, planes)`` of a lat-long map read a block of rows at a time, the pixel
    policy applied (``nonfinite="clamp"`` to the range in ``env.stats``, which a first
    :func:`traverse` found): a generator, the next block read while the caller works on
    this one (:func:`_read_ahead`), so at most two blocks are in memory."""
    reader, policy = env.header, env.pixels
    step = reader.block_rows(max(1 << 20, env.read.memory_limit // 16))
    hi = env.stats["max_value"] if env.stats else 0.0
    lo = env.stats["min_value"] if env.stats else 0.0
    starts = list(range(0, env.height, step))
    for y0, planes in _read_ahead(starts, lambda y: reader.read_rows(y, min(env.height, y + step))):
        yield y0, _fix_block(planes, policy.nonfinite, policy.negative, hi, lo)


def apply_policy(planes, path: str, policy: PixelPolicy) -> tuple[list[np.ndarray], dict]:
    """Scan whole planes once and apply the pixel policy; returns ``(planes, stats)``.

    Raises :class:`~shbake.errors.NumericalError` for NaN/Inf texels under
    ``nonfinite="error"``.  Writable planes are fixed in place.
    """
    st = _Stats()
    st.scan(planes, 0)
    st.check(path, policy.nonfinite)
    stats = st.as_dict(policy.nonfinite)
    if st.nonfinite or policy.negative == "clamp":
        planes = _fix_block(
            planes, policy.nonfinite, policy.negative, stats["max_value"], stats["min_value"]
        )
    return list(planes), stats


def traverse(
    env: EnvMap,
    kernel: Callable[[int, list[tuple[int, list[np.ndarray]]]], None],
    *,
    restart: Callable[[], None] | None = None,
    align: int = 1,
) -> float:
    """Read a streamed map a block of rows at a time and hand each block to ``kernel``.

    ``kernel(start, blocks)`` receives the first row of a span and its blocks
    ``[(y0, planes), ...]`` with the pixel policy applied: one block for a
    lat-long or cross image, the same rows of all six faces for a cube strip
    (they share one kernel per texel row).  Blocks are about 1/16 of the
    memory limit and a multiple of ``align`` rows.  With ``nonfinite="clamp"``
    and NaN/Inf present the finite range is known only at the end, so
    ``restart()`` is called and the map is traversed again.  Fills
    ``env.stats``; returns the seconds spent reading.
    """
    reader = env.header
    policy = env.pixels
    w, h = reader.width, reader.height
    step = reader.block_rows(max(1 << 20, env.read.memory_limit // 16))
    step = max(align, step - step % align)
    stats = _Stats()
    t_read = 0.0

    def read(y0, y1):
        return reader.read_rows(y0, y1)

    def spans_read(spans):  # (span, blocks); t_read: the time spent waiting for them
        nonlocal t_read
        t = time.perf_counter()
        for span, blks in _read_ahead(spans, blocks):
            t_read += time.perf_counter() - t
            yield span, blks
            t = time.perf_counter()

    strip = env.layout == "cube-strip"
    if strip:
        s = w
        fstep = max(1, step // 6)
        spans = [(r0, min(s, r0 + fstep)) for r0 in range(0, s, fstep)]
    else:
        end = (h // align) * align
        spans = [(y0, min(end, y0 + step)) for y0 in range(0, end, step)]

    def blocks(span):
        a, b = span
        if strip:
            return [(f * w + a, read(f * w + a, f * w + b)) for f in range(6)]
        return [(a, read(a, b))]

    going = True
    for span, read_blocks in spans_read(spans):
        for y0, planes in read_blocks:
            if stats.scan(planes, y0) and policy.nonfinite != "zero":
                going = False  # error: count them all; clamp: needs the global range first
        if going:
            kernel(
                span[0],
                [(y0, _fix_block(p, policy.nonfinite, policy.negative, 0.0, 0.0))
                 for y0, p in read_blocks],
            )  # fmt: skip
    stats.check(env.path, policy.nonfinite)
    env.stats = stats.as_dict(policy.nonfinite)
    if not going:  # clamp: a second pass with the finite range known
        hi, lo = env.stats["max_value"], env.stats["min_value"]
        if restart is not None:
            restart()
        for span, read_blocks in spans_read(spans):
            kernel(
                span[0],
                [(y0, _fix_block(p, policy.nonfinite, policy.negative, hi, lo))
                 for y0, p in read_blocks],
            )  # fmt: skip
    return t_read


def _read_ahead(items: list, read: Callable):
    """``(item, read(item))`` for every item, ``read`` of the next item running in a
    thread while the caller works on the current one.

    The decoders release the GIL for most of a read, so a block is decoded
    while the previous one is scanned and projected; one read ahead, so at
    most two blocks are in memory.  The read in flight is always waited for
    (also when the caller stops early or fails): no decode, and none of its
    captured output descriptors, outlives the traversal.  Errors of a read
    are raised in the caller, in order.
    """
    if len(items) < 2:
        for item in items:
            yield item, read(item)
        return
    box: dict = {}

    def fetch(item):
        try:
            box["value"] = read(item)
        except BaseException as e:  # noqa: BLE001 - raised in the caller
            box["error"] = e

    pending = threading.Thread(target=fetch, args=(items[0],), name="shbake-read", daemon=True)
    pending.start()
    try:
        for i, item in enumerate(items):
            pending.join()
            if "error" in box:
                raise box.pop("error")
            value = box.pop("value")
            if i + 1 < len(items):
                pending = threading.Thread(
                    target=fetch, args=(items[i + 1],), name="shbake-read", daemon=True
                )
                pending.start()
            yield item, value
    finally:
        pending.join()


class _Stats:
    """Peak, minimum, negative and non-finite counts, accumulated block by block."""

    def __init__(self):
        self.peak = -math.inf
        self.low = math.inf
        self.negative = 0
        self.nonfinite = 0
        self.first_bad = None  # (y, x) in raster order
        self.texels = 0

    def scan(self, planes: list[np.ndarray], y0: int) -> int:
        """Add rows ``y0 ..`` (one block); return the block's non-finite count.

        One pass over each plane, by cache-sized blocks of rows: ``min`` and
        ``max`` of a block (the second reads it from cache), the negative count
        only when its minimum is negative, the NaN/Inf search only when its
        minimum or maximum is not finite.  No temporary of a plane's size is
        made.  Half floats are ranked by their bits (:func:`_half_keys`):
        numpy's float16 reductions are some 30 times slower than float32 ones.
        """
        self.texels += planes[0].size
        block_bad = 0
        for p in planes:
            if p.ndim != 2:  # six stacked faces: the rows of each face in turn
                p = p.reshape(-1, p.shape[-1])
            step = _chunk_rows(p)
            keys = np.empty((step, p.shape[1]), np.int16) if p.dtype == np.float16 else None
            lo, hi, neg = math.inf, -math.inf, 0
            for r0 in range(0, p.shape[0], step):
                c = p[r0 : r0 + step]
                if keys is not None:
                    k = _half_keys(c, keys[: c.shape[0]])
                    k_lo, k_hi = int(k.min()), int(k.max())
                    if -_HALF_INF_KEY < k_lo and k_hi < _HALF_INF_KEY:  # all finite
                        lo, hi = min(lo, _half_of_key(k_lo)), max(hi, _half_of_key(k_hi))
                        if k_lo < -1:  # below -0
                            neg += int(np.count_nonzero(k < -1))
                        continue
                    c = c.astype(np.float32)  # NaN or Inf in this block
                c_lo, c_hi = c.min(), c.max()
                if not (math.isfinite(c_lo) and math.isfinite(c_hi)):
                    ok = np.isfinite(c)
                    block_bad += int(c.size - np.count_nonzero(ok))
                    y = int(np.flatnonzero(~ok.all(axis=1))[0])
                    pos = (y0 + r0 + y, int(np.flatnonzero(~ok[y])[0]))
                    if self.first_bad is None or pos < self.first_bad:
                        self.first_bad = pos
                    c = c[ok]
                    if c.size == 0:
                        continue
                    c_lo, c_hi = c.min(), c.max()
                lo, hi = min(lo, float(c_lo)), max(hi, float(c_hi))
                if c_lo < 0:
                    neg += int(np.count_nonzero(c < 0))
            self.peak, self.low = max(self.peak, hi), min(self.low, lo)
            self.negative += neg
        self.nonfinite += block_bad
        return block_bad

    def check(self, path: str, policy: str) -> None:
        if self.nonfinite and policy == "error":
            y, x = self.first_bad
            raise NumericalError(
                f"{path}: {self.nonfinite} non-finite values (NaN or Inf; half-float maps "
                f"overflow to Inf above 65504), the first at pixel x={x}, y={y} "
                "(use --nonfinite zero or clamp to accept them)"
            )

    def as_dict(self, policy: str) -> dict:
        peak, low = self.peak, self.low
        if peak == -math.inf:  # no finite texel at all
            peak = low = 0.0
        if self.nonfinite and policy == "zero":
            peak, low = max(peak, 0.0), min(low, 0.0)
        return {
            "texels": int(self.texels),
            "max_value": peak,
            "min_value": low,
            "negative_values": int(self.negative),
            "nonfinite_values": int(self.nonfinite),
        }


def _chunk_rows(p: np.ndarray) -> int:
    return max(1, (1 << 16) // max(1, p.shape[-1]))  # 256 KiB of float32: stays in L2


#: The key (:func:`_half_keys`) of +Inf; -Inf is ``-_HALF_INF_KEY - 1``, NaNs lie beyond both.
_HALF_INF_KEY = 0x7C00


def _half_keys(c: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Integer keys ordered as the float16 values ``c`` are (int16, into ``out``).

    A half float is sign and magnitude: its bits read as int16 order the
    non-negative values; flipping the magnitude bits of the negative ones
    orders those too (-0 becomes -1, -x below it).  Three integer passes over
    a cached block, against numpy's unvectorized float16 ``min``/``max``.
    """
    bits = c.view(np.int16)
    np.right_shift(bits, 15, out=out)
    np.bitwise_and(out, 0x7FFF, out=out)
    np.bitwise_xor(out, bits, out=out)
    return out


def _half_of_key(k: int) -> float:
    """The float value of a :func:`_half_keys` key (-0 as 0)."""
    bits = k ^ 0x7FFF if k < 0 else k
    return float(np.array(bits, dtype=np.int16).view(np.float16)) + 0.0


def _row_chunks(p: np.ndarray):
    """Cache-sized blocks of rows of a 2-D plane (their temporaries stay small)."""
    step = _chunk_rows(p)
    for r0 in range(0, p.shape[0], step):
        yield p[r0 : r0 + step]


def _fix_block(planes, policy: str, negative: str, hi: float, lo: float) -> list[np.ndarray]:
    """Apply the non-finite policy (zero, clamp to [lo, hi]) and ``--negative clamp``.

    Writable planes (the pipeline's own decodes) are fixed **in place**, so a
    whole image is never held twice; read-only ones (a block the OpenEXR row
    reader returned) are copied first.  Half floats stay half: ``lo`` and
    ``hi`` are values of the map, and 0 is exact.
    """
    out = []
    for p in planes:
        bad = policy != "error" and any(
            not np.isfinite(c).all() for c in _row_chunks(p.reshape(-1, p.shape[-1]))
        )
        if (bad or negative == "clamp") and not (p.flags.writeable and p.flags.c_contiguous):
            p = np.array(p)
        if bad:
            for c in _row_chunks(p.reshape(-1, p.shape[-1])):  # views: p is contiguous
                if policy == "zero":
                    c[~np.isfinite(c)] = 0
                else:
                    np.nan_to_num(c, copy=False, nan=0.0, posinf=hi, neginf=lo)
        if negative == "clamp":
            np.maximum(p, 0, out=p)
        out.append(p)
    return out
