"""Reading and writing HDR images (OpenEXR, Radiance .hdr, other float formats).

This module knows images, channels, layers, parts, levels and header
attributes; it knows nothing of spherical harmonics.  Pixels are returned as
**channel planes** (a list of ``(H, W)`` arrays in the file's own pixel
type), the form OpenEXR decodes into, so no interleaved copy is ever made.

Two ways in:

* :func:`read_image` decodes the whole image (EXR level 0 with the OpenEXR
  Python bindings, planar and threaded: :data:`DECODE_THREADS`; everything
  else with OpenImageIO, block by block into planes allocated once);
* :func:`open_image` returns an :class:`ImageReader` that knows the header
  (size, channels, pixel type, parts, levels, windows) *before* any pixel is
  decoded and reads **blocks of rows** with :meth:`ImageReader.read_rows`
  (the OpenEXR row reader for single-part scanline EXRs, else OpenImageIO
  ``read_scanlines`` / ``read_tiles``), so a huge map is processed in
  bounded memory.  A single-part scanline EXR at level 0 (the usual HDRI) is
  opened with the OpenEXR bindings alone: OpenImageIO is not even imported.

What is read
------------
* **Data window.**  The map is the EXR *data window*, wherever it sits; the
  display window is ignored (it only says where the data would be shown).
* **Parts and levels.**  Part 0 and level 0 unless ``part`` (index or name)
  or ``level`` (a mip level of a tiled, mip-mapped file) say otherwise.
* **Channels.**  ``R,G,B`` (or a single ``Y``) at the top level, or in the
  layer ``layer`` (``diffuse`` → ``diffuse.R/G/B``); a file whose only
  colour channels sit in one layer uses that layer.
* **Size limit.**  An image declaring more than ``max_pixels`` pixels is
  refused from its header alone, before anything is allocated.

The OpenEXR library prints some diagnostics straight to the process's file
descriptors 1 and 2; they are captured at descriptor level (never reaching
the user's terminal or a JSON output pipe) and folded into the one-line
error.

Conventions for the attributes written: ``envmap`` (OpenEXR ``Envmap``:
``latlong`` or ``cube``) and ``chromaticities`` (OpenEXR ``Chromaticities``,
``(rx, ry, gx, gy, bx, by, wx, wy)``), so OpenEXR tools and renderers treat
the output as an environment map in a known colour space.
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import io
import os
import sys
import threading
from dataclasses import dataclass, field

import numpy as np

from shbake.conventions import DEFAULT_MAX_PIXELS
from shbake.errors import InputError, OutputError, UsageError

__all__ = [
    "ImageData",
    "count_levels",
    "ImageReader",
    "open_image",
    "read_image",
    "write_image",
    "file_sha256",
    "BackgroundSha256",
    "DEFAULT_MAX_PIXELS",
]

_EXR_MAGIC = b"\x76\x2f\x31\x01"


@dataclass
class ImageData:
    """A decoded image: channel planes plus what the file says about them."""

    path: str
    planes: list[np.ndarray]
    channels: list[str]
    pixel_type: str
    envmap: str | None = None
    chromaticities: tuple[float, ...] | None = None
    file_size: int = 0
    reader: str = ""
    attributes: dict = field(default_factory=dict)

    @property
    def width(self) -> int:
        return int(self.planes[0].shape[1])

    @property
    def height(self) -> int:
        return int(self.planes[0].shape[0])

    def pixels(self, dtype=np.float64) -> np.ndarray:
        """An interleaved ``(H, W, C)`` copy in ``dtype``."""
        return np.stack([p.astype(dtype, copy=False) for p in self.planes], axis=-1)


def file_sha256(path: str) -> str:
    """SHA-256 of a file's bytes, hex."""
    h = hashlib.sha256()
    buf = bytearray(1 << 22)
    view = memoryview(buf)
    with open(path, "rb") as f:
        while k := f.readinto(buf):
            h.update(view[:k])  # hashlib releases the GIL while it hashes a chunk
    return h.hexdigest()


class BackgroundSha256:
    """:func:`file_sha256` of a file, computed in a thread while the caller goes on.

    Hashing releases the GIL, so the hash of a map runs on a second core while
    the map is decoded and projected (50 ms for a 64 MB file here).
    :meth:`result` waits for it (and raises what hashing raised).  A file of
    at most :data:`SYNC_HASH_BYTES` is hashed by :meth:`result` itself: it
    takes less time than starting a thread (about 1 ms on a small VM).
    """

    #: Files up to this size are hashed when the hash is asked for, in the caller.
    SYNC_HASH_BYTES = 1 << 20

    def __init__(self, path: str):
        self._path = path
        self._value: str | None = None
        self._error: BaseException | None = None
        self._thread = None
        try:
            small = os.path.getsize(path) <= self.SYNC_HASH_BYTES
        except OSError:
            small = False  # the thread meets the error and result() raises it
        if not small:
            self._thread = threading.Thread(target=self._run, name="shbake-sha256", daemon=True)
            self._thread.start()

    def _run(self) -> None:
        try:
            self._value = file_sha256(self._path)
        except BaseException as e:  # noqa: BLE001 - handed to result()
            self._error = e

    def result(self) -> str:
        if self._thread is None:
            if self._value is None and self._error is None:
                self._run()
        else:
            self._thread.join()
        if self._error is not None:
            raise self._error
        return self._value


def _c_fflush() -> None:
    # flush Python's streams (pybind11's py::print writes to sys.stdout) and C
    # stdio (std::cout is synced with it), so nothing the library printed while
    # captured is flushed later onto the real stdout
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    with contextlib.suppress(Exception):
        ctypes.CDLL(None).fflush(None)


def _capture_file():
    """An anonymous file for captured output: in memory (``memfd_create``) where the
    system has it, else a temporary file (``tempfile`` is imported only then)."""
    if hasattr(os, "memfd_create"):
        try:
            return open(os.memfd_create("shbake-capture", os.MFD_CLOEXEC), "w+b")  # noqa: SIM115
        except OSError:
            pass
    import tempfile

    return tempfile.TemporaryFile()


@contextlib.contextmanager
def _captured_fds():
    """Redirect fds 1 and 2 to an anonymous file; yield a callable returning the text.

    Python's own buffers are flushed first (what was printed before goes
    where it belongs) and the C stdio buffers before the descriptors are
    restored (what the library printed stays in the capture), so a JSON
    document being written to stdout is never corrupted.
    """
    _c_fflush()
    cap = _capture_file()
    py_cap = io.StringIO()  # pybind11's py::print writes to sys.stdout, whatever it is
    py_saved = (sys.stdout, sys.stderr)
    saved = []
    try:
        for fd in (1, 2):
            try:
                saved.append((fd, os.dup(fd)))
                os.dup2(cap.fileno(), fd)
            except OSError:
                pass
        sys.stdout = sys.stderr = py_cap

        def text() -> str:
            _c_fflush()
            size = os.fstat(cap.fileno()).st_size
            cap.seek(max(0, size - 8192))
            return cap.read().decode("utf-8", "replace") + py_cap.getvalue()[-8192:]

        yield text
    finally:
        _c_fflush()
        sys.stdout, sys.stderr = py_saved
        for fd, old in saved:
            os.dup2(old, fd)
            os.close(old)
        cap.close()


def _fold(msg: str, captured: str, path: str = "") -> str:
    """`` (detail)`` from an exception message and what the library printed, or ``""``."""
    lines = []
    for raw in (captured + "\n" + msg).splitlines():
        line = " ".join(raw.replace(path, "").split()).strip(" :")
        if path:
            line = line.replace(os.path.basename(path), "").strip(" :")
        if not line or line in lines:
            continue
        if line in ("list index out of range", "Unable to open '' for read") or line.startswith(
            "Warning: Exception raised"
        ):
            continue
        lines.append(line)
    text = "; ".join(lines[:2])
    if len(text) > 200:
        text = text[:197] + "..."
    return f" ({text})" if text else ""


def _check_readable(path: str) -> int:
    if not isinstance(path, str) or not path:
        raise UsageError("no input file given")
    if not os.path.exists(path):
        raise InputError(f"{path}: no such file")
    if os.path.isdir(path):
        raise InputError(f"{path}: is a folder, not an image file")
    try:
        with open(path, "rb") as f:
            f.read(1)
    except PermissionError:
        raise InputError(f"{path}: permission denied (cannot read the file)") from None
    except OSError as e:
        raise InputError(f"{path}: cannot be read ({e.strerror or e})") from None
    size = os.path.getsize(path)
    if size == 0:
        raise InputError(f"{path}: the file is empty")
    return size


def _layers(names: list[str]) -> list[str]:
    return sorted({n.rsplit(".", 1)[0] for n in names if "." in n})


def _pick_channels(path: str, names: list[str], layer: str | None) -> tuple[list[str], list[str]]:
    """Choose the file channels to read; return (file names, output names)."""
    if layer:
        pref = layer.rstrip(".") + "."
        cand = {
            n[len(pref) :]: n for n in names if n.startswith(pref) and "." not in n[len(pref) :]
        }
        if not cand:
            have = ", ".join(_layers(names)) or "none"
            raise InputError(f"{path}: no layer named {layer!r} (layers: {have})")
    else:
        cand = {n: n for n in names if "." not in n}
    upper = {k.upper(): v for k, v in cand.items()}
    if all(c in upper for c in "RGB"):
        return [upper[c] for c in "RGB"], ["R", "G", "B"]
    if "Y" in upper:
        return [upper["Y"]], ["Y"]
    if not layer:
        layers = _layers(names)
        if len(layers) == 1 and not any(c in upper for c in "RGB"):
            return _pick_channels(path, names, layers[0])
        if layers and not any(c in upper for c in "RGB"):
            raise InputError(
                f"{path}: several layers ({', '.join(layers)}) and no R,G,B at the top; "
                "choose one with --layer"
            )
    rgb = [c for c in "RGB" if c in upper]
    if rgb:
        missing = ",".join(c for c in "RGB" if c not in upper)
        raise InputError(f"{path}: has {','.join(rgb)} but no {missing} channel")
    where = f"layer {layer!r}" if layer else "the file"
    raise InputError(
        f"{path}: no usable colour channels in {where} (found {', '.join(names) or 'none'}; "
        "need R,G,B or Y)"
    )


#: Threads the OpenEXR library decodes with; ``None``: one per core available to
#: the process (the bindings' own default is none: a decode then runs on one core).
#: Set it (e.g. to 1 in each worker of a process pool) before the first decode.
DECODE_THREADS: int | None = None

_pool_lock = threading.Lock()
_pool_users = 0  # decodes running with the pool shbake started


def _decode_thread_count(openexr) -> int:
    if DECODE_THREADS is not None:
        return int(DECODE_THREADS)
    if _pool_users == 0 and openexr.global_thread_count() != 0:
        return 0  # the application chose a pool itself: leave it alone
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


@contextlib.contextmanager
def _decode_threads(openexr):
    """OpenEXR's global thread pool, with one thread per core, for one decode.

    The pool is started before and stopped after each decode (a fraction of a
    millisecond), never left running: a process forked while it runs would
    inherit a pool whose threads do not exist in the child, and hang or crash
    on its first decode.  (The bindings hold the GIL while they decode, so no
    Python thread can fork meanwhile.)  An ``InputFile`` takes its thread
    count when it is made, so one is made inside this context too.
    """
    global _pool_users
    n = _decode_thread_count(openexr)
    if n <= 1:
        yield
        return
    with _pool_lock:
        if _pool_users == 0:
            openexr.set_global_thread_count(n)
        _pool_users += 1
    try:
        yield
    finally:
        with _pool_lock:
            _pool_users -= 1
            if _pool_users == 0:
                openexr.set_global_thread_count(0)


def _oiio():
    import OpenImageIO as oiio

    # shbake checks sizes itself (max_pixels) before decoding anything
    oiio.attribute("limits:imagesize_MB", 0)
    return oiio


def _ptype(fmt) -> str:
    f = str(fmt)
    return "half" if "half" in f else "float" if "float" in f or "double" in f else "uint"


_ITEMSIZE = {"half": 2, "float": 4, "uint": 4}
_DTYPE = {"half": np.float16, "float": np.float32, "uint": np.float32}


class ImageReader:
    """An open image: header facts now, pixels later, a block of rows at a time.

    Attributes
    ----------
    path, width, height : the map (the EXR data window of the chosen part and level)
    channels : output channel names, ``["R", "G", "B"]`` or ``["Y"]``
    pixel_type : ``"half"``, ``"float"`` or ``"uint"`` (integer files are read as float)
    envmap, chromaticities : OpenEXR attributes, or ``None``
    part, level : what is read
    data_window, display_window : ``((x0, y0), (x1, y1))`` of the EXR, or ``None``
    whole_bytes : memory a whole-image decode (:meth:`read_all`) needs
    row_bytes : memory one decoded row of a block read needs
    """

    def __init__(self, path: str, file_size: int):
        self.path = path
        self.file_size = file_size
        self.width = self.height = 0
        self.channels: list[str] = []
        self.file_channels: list[str] = []
        self.pixel_type = "float"
        self.envmap: str | None = None
        self.chromaticities: tuple[float, ...] | None = None
        self.part = 0
        self.level = 0
        self.data_window = None
        self.display_window = None
        self.is_exr = False
        self.attributes: dict = {}
        self.whole_bytes = 0
        #: transfer function of integer (LDR) files: "sRGB", "gamma G", or None (linear)
        self.transfer: str | None = None
        #: bits per channel of integer files (8, 16), 0 for float files
        self.bit_depth = 0
        self._inp = None
        self._oiio_idx: list[int] = []
        self._chrange = (0, 0)
        self._tile_h = 0
        self._origin = (0, 0)
        self._legacy = None
        self._planar_ok = False  # set for single-part scanline EXRs at level 0

    # -- header -----------------------------------------------------------------
    @property
    def row_bytes(self) -> int:
        """Bytes of one decoded row as read by :meth:`read_rows` (all channels read)."""
        if self._planar_ok:  # the OpenEXR row reader decodes the chosen channels only
            ch = len(self.file_channels)
        else:
            ch = max(1, self._chrange[1] - self._chrange[0])
        return self.width * ch * _ITEMSIZE[self.pixel_type]

    @property
    def tile_height(self) -> int:
        """Rows per tile (0 for scanline files): blocks are aligned to it."""
        return self._tile_h

    def block_rows(self, budget_bytes: int) -> int:
        """Rows per block so that one decoded block takes about ``budget_bytes``."""
        rows = max(1, int(budget_bytes) // max(1, self.row_bytes))
        if self._tile_h > 1:
            rows = max(self._tile_h, rows - rows % self._tile_h)
        return min(rows, self.height)

    # -- pixels -----------------------------------------------------------------
    def _open_oiio(self):
        if self._inp is not None:
            return self._inp
        oiio = _oiio()
        with _captured_fds() as captured:
            inp = oiio.ImageInput.open(self.path)
            err = "" if inp is not None else oiio.geterror()
            cap = captured()
        if inp is None:
            raise InputError(
                f"{self.path}: cannot be opened as an image{_fold(err, cap, self.path)}"
            )
        self._inp = inp
        return inp

    def read_rows(self, y0: int, y1: int) -> list[np.ndarray]:
        """Planes ``(y1 - y0, W)`` of rows ``y0 .. y1 - 1`` (0 is the top of the data window).

        The planes are contiguous and hold the file's pixel type (float16 or float32).
        """
        if not 0 <= y0 < y1 <= self.height:
            raise ValueError(f"rows {y0}..{y1 - 1} outside the image of height {self.height}")
        if self._planar_ok:
            planes = self._read_rows_planar(y0, y1)
            if planes is not None:
                return planes
        if not self._oiio_idx:  # the header came from the OpenEXR bindings alone
            planar = self._planar_ok
            _oiio_header(self, self.level)
            self._planar_ok = planar
        inp = self._open_oiio()
        fmt = "half" if self.pixel_type == "half" else "float"
        cb, ce = self._chrange
        ox, oy = self._origin
        with _captured_fds() as captured:
            if self._tile_h > 0:
                t = self._tile_h
                a0 = y0 - y0 % t
                a1 = min(self.height, y1 + (-y1) % t)
                blk = inp.read_tiles(
                    self.part, self.level, ox, ox + self.width, oy + a0, oy + a1, 0, 1, cb, ce, fmt
                )
                if blk is not None:
                    blk = blk[y0 - a0 : y1 - a0]
            else:
                blk = inp.read_scanlines(self.part, self.level, oy + y0, oy + y1, 0, cb, ce, fmt)
            err = inp.geterror() if blk is None else ""
            cap = captured() if blk is None else ""
        if blk is None or getattr(blk, "size", 0) == 0:
            raise InputError(
                f"{self.path}: the pixel data is damaged or cut short near rows {y0}..{y1 - 1}"
                f"{_fold(err, cap, self.path)}"
            )
        blk = np.asarray(blk).reshape(y1 - y0, self.width, ce - cb)
        # de-interleave once: contiguous planes make every later pass (stats,
        # float64 conversion) run at memory speed
        out = np.empty((len(self._oiio_idx), y1 - y0, self.width), dtype=blk.dtype)
        for k, i in enumerate(self._oiio_idx):
            out[k] = blk[:, :, i - cb]
        return decode_transfer(list(out), self.transfer)

    def _read_rows_planar(self, y0: int, y1: int) -> list[np.ndarray] | None:
        """Rows of a single-part scanline EXR, planar, via the OpenEXR bindings' row reader.

        ``OpenEXR.InputFile.channels`` decodes a range of scanlines straight
        into one buffer per channel (no interleaving, threaded); it is the
        cheapest block reader.  Returns ``None`` when the bindings lack it
        (OpenImageIO is used instead).
        """
        try:
            import Imath
            import OpenEXR

            if self._legacy is None:
                with _decode_threads(OpenEXR):
                    self._legacy = OpenEXR.InputFile(self.path)
            kind = Imath.PixelType.HALF if self.pixel_type == "half" else Imath.PixelType.FLOAT
            ptype = Imath.PixelType(kind)
        except (ImportError, AttributeError, TypeError):
            self._planar_ok = False
            return None
        except Exception as e:  # noqa: BLE001 - the bindings raise OSError or RuntimeError
            why = _fold(str(e), "", self.path)
            raise InputError(f"{self.path}: cannot be read{why}") from None
        oy = self._origin[1]
        dtype = _DTYPE[self.pixel_type] if self.pixel_type == "half" else np.float32
        with _captured_fds() as captured, _decode_threads(OpenEXR):
            try:
                raw = self._legacy.channels(self.file_channels, ptype, oy + y0, oy + y1 - 1)
                msg = None
            except Exception as e:  # noqa: BLE001
                msg, cap = str(e), captured()
        if msg is not None:
            raise InputError(
                f"{self.path}: the pixel data is damaged or cut short near rows {y0}..{y1 - 1}"
                f"{_fold(msg, cap, self.path)}"
            )
        shape = (y1 - y0, self.width)
        planes = [np.frombuffer(b, dtype=dtype) for b in raw]
        if any(p.size != shape[0] * shape[1] for p in planes):
            raise InputError(f"{self.path}: the pixel data does not fit the data window")
        return [p.reshape(shape) for p in planes]

    def read_all(self) -> ImageData:
        """Decode the whole image (level 0 of an EXR with the OpenEXR bindings)."""
        if self.is_exr and self.level == 0:
            planes = self._read_exr_whole()
            reader = "openexr"
        else:
            planes = self._read_by_blocks()
            reader = "openimageio"
        return ImageData(
            path=self.path,
            planes=planes,
            channels=list(self.channels),
            pixel_type=self.pixel_type,
            envmap=self.envmap,
            chromaticities=self.chromaticities,
            file_size=self.file_size,
            reader=reader,
            attributes=dict(self.attributes),
        )

    def _read_by_blocks(self) -> list[np.ndarray]:
        """The whole image, a block of rows at a time, into planes allocated once.

        OpenImageIO decodes interleaved; de-interleaving block by block keeps
        one image in memory, not an interleaved one and its planes.
        """
        rows = self.block_rows(16 << 20)
        first = self.read_rows(0, rows)
        out = np.empty((len(first), self.height, self.width), dtype=first[0].dtype)
        for y0 in range(0, self.height, rows):
            y1 = min(self.height, y0 + rows)
            for k, p in enumerate(first if y0 == 0 else self.read_rows(y0, y1)):
                out[k, y0:y1] = p
        return list(out)

    def _read_exr_whole(self) -> list[np.ndarray]:
        import OpenEXR

        with _captured_fds() as captured, _decode_threads(OpenEXR):
            try:
                f = OpenEXR.File(self.path, separate_channels=True)
                chans = f.parts[self.part].channels
                planes = [np.ascontiguousarray(chans[n].pixels) for n in self.file_channels]
                msg = None
            except Exception as e:  # noqa: BLE001 - the bindings raise plain RuntimeError
                msg, cap = str(e), captured()
        if msg is not None:
            raise InputError(
                f"{self.path}: the pixel data is damaged or cut short{_fold(msg, cap, self.path)}"
            )
        if any(p.ndim != 2 or p.shape != (self.height, self.width) for p in planes):
            raise InputError(f"{self.path}: channels are subsampled or of unexpected shape")
        if planes[0].dtype not in (np.float16, np.float32):
            planes = [p.astype(np.float32) for p in planes]
        return planes

    def close(self) -> None:
        if self._legacy is not None:
            with contextlib.suppress(Exception):
                self._legacy.close()
            self._legacy = None
        if self._inp is not None:
            with contextlib.suppress(Exception):
                self._inp.close()
            self._inp = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        self.close()


def _too_big(path: str, width: int, height: int, max_pixels: int) -> None:
    if width * height > max_pixels:
        raise InputError(
            f"{path}: declares {width}×{height} = {width * height} pixels, over the limit of "
            f"{max_pixels} (raise it with --max-pixels if the file is genuine)"
        )


def _part_index(path, names: list, part) -> int:
    if part is None:
        return 0
    if isinstance(part, int) or str(part).isdigit():
        i = int(part)
        if not 0 <= i < len(names):
            raise InputError(f"{path}: has {len(names)} part(s) (0..{len(names) - 1}); no part {i}")
        return i
    if part not in names:
        shown = ", ".join(repr(n) for n in names)
        raise InputError(f"{path}: no part named {part!r} (parts: {shown})")
    return names.index(part)


def _exr_header(r: ImageReader, layer, part, level, max_pixels) -> None:
    try:
        _exr_header_fields(r, layer, part, level, max_pixels)
    except (UnicodeDecodeError, KeyError, TypeError, IndexError, OverflowError) as e:
        # the bindings parsed a header whose attributes are garbage
        what = "a name is not valid text" if isinstance(e, UnicodeDecodeError) else str(e)[:80]
        raise InputError(f"{r.path}: the OpenEXR header is damaged ({what})") from None


def _exr_header_fields(r: ImageReader, layer, part, level, max_pixels) -> None:
    import OpenEXR

    path = r.path
    with _captured_fds() as captured:
        try:
            head = OpenEXR.File(path, header_only=True)
            parts = head.parts
            msg = None
        except Exception as e:  # noqa: BLE001
            msg, cap = str(e), captured()
    if msg is not None:
        if "codec can't decode" in msg:
            msg = "a name in it is not valid text"
        raise InputError(
            f"{path}: not a readable OpenEXR file, the header is damaged or cut short"
            f"{_fold(msg, cap, path)}"
        )
    if not parts:
        raise InputError(f"{path}: the OpenEXR file holds no image part")
    names = [p.header.get("name") or str(i) for i, p in enumerate(parts)]
    index = _part_index(path, names, part)
    header = parts[index].header
    kind = str(header.get("type", "")).lower()
    if "deep" in kind:
        raise InputError(f"{path}: part {index} holds deep data, not a flat image")
    (x0, y0), (x1, y1) = (tuple(int(v) for v in w) for w in header["dataWindow"])
    width, height = x1 - x0 + 1, y1 - y0 + 1
    if width < 1 or height < 1:
        raise InputError(f"{path}: empty data window ({width}×{height} pixels)")
    _too_big(path, width, height, max_pixels)
    r.data_window = ((x0, y0), (x1, y1))
    dw = header.get("displayWindow")
    if dw is not None:
        r.display_window = tuple(tuple(int(v) for v in w) for w in dw)
    file_names = [c.name for c in header["channels"]]
    r.file_channels, r.channels = _pick_channels(path, file_names, layer)
    for c in header["channels"]:
        if c.name in r.file_channels and (c.xSampling != 1 or c.ySampling != 1):
            raise InputError(f"{path}: channel {c.name} is subsampled; shbake needs full channels")
    env = header.get("envmap")
    r.envmap = None if env is None else ("cube" if "CUBE" in str(env).upper() else "latlong")
    chrom = header.get("chromaticities")
    r.chromaticities = tuple(float(v) for v in chrom) if chrom is not None else None
    r.attributes = {"compression": str(header.get("compression", "")).split(".")[-1]}
    if part is not None:
        r.attributes["part_name"] = names[index]
    r.attributes["parts"] = len(parts)
    tiles = header.get("tiles")
    r.part, r.width, r.height, r.is_exr = index, width, height, True
    # the OpenEXR bindings decode every channel of every part
    total = 0
    for p in parts:
        (a0, b0), (a1, b1) = p.header["dataWindow"]
        total += (int(a1) - int(a0) + 1) * (int(b1) - int(b0) + 1) * len(p.header["channels"]) * 4
    r.whole_bytes = total
    lv = int(level or 0)
    if lv < 0:
        raise UsageError(f"--level must be 0 or more, got {lv}")
    if lv == 0 and tiles is None and len(parts) == 1 and _exr_types(r, x0, y0):
        return  # OpenImageIO (~25 ms to import) is not needed for this file
    _oiio_header(r, level)


#: Imath ``PixelType`` values: UINT, HALF, FLOAT.
_IMATH_TYPES = {0: "uint", 1: "half", 2: "float"}


def _exr_types(r: ImageReader, x0: int, y0: int) -> bool:
    """Pixel types of a single-part scanline EXR from the OpenEXR bindings alone.

    ``OpenEXR.File(header_only=True)`` does not give them; the older
    ``InputFile`` header does, and the same ``InputFile`` is the row reader of
    :meth:`ImageReader.read_rows`.  ``False`` (OpenImageIO reads the header)
    when it cannot tell.
    """
    try:
        import OpenEXR

        with _captured_fds(), _decode_threads(OpenEXR):
            inp = OpenEXR.InputFile(r.path)  # made with the decode threads: it keeps them
            chans = inp.header()["channels"]
            types = {_IMATH_TYPES[int(chans[n].type.v)] for n in r.file_channels}
    except Exception:  # noqa: BLE001 - any doubt: let OpenImageIO look
        return False
    r.pixel_type = "half" if types == {"half"} else "float" if "uint" not in types else "uint"
    r._legacy = inp
    r._tile_h = 0
    r._origin = (x0, y0)
    r.level = 0
    r._planar_ok = True
    return True


def _oiio_header(r: ImageReader, level) -> None:
    """Fill formats, levels and channel indices from OpenImageIO (header only)."""
    path = r.path
    inp = r._open_oiio()
    lv = int(level or 0)
    if lv < 0:
        raise UsageError(f"--level must be 0 or more, got {lv}")
    if not inp.seek_subimage(r.part, lv):
        count = 0
        while inp.seek_subimage(r.part, count):
            count += 1
        if lv > 0:
            raise InputError(
                f"{path}: has {count} resolution level(s) (0..{max(count - 1, 0)}); no level {lv}"
            )
        raise InputError(f"{path}: part {r.part} cannot be read{_fold(inp.geterror(), '')}")
    spec = inp.spec()
    names = list(spec.channelnames)
    if not r.is_exr:
        r.file_channels, r.channels = _pick_channels(path, names, None)
    try:
        idx = [names.index(n) for n in r.file_channels]
    except ValueError:
        raise InputError(f"{path}: the channels in the header do not match the image") from None
    r._oiio_idx = idx
    r._chrange = (min(idx), max(idx) + 1)
    formats = [spec.channelformat(i) for i in idx]
    types = {_ptype(f) for f in formats}
    r.pixel_type = "half" if types == {"half"} else "float" if "uint" not in types else "uint"
    r._tile_h = int(spec.tile_height) if spec.tile_width > 0 else 0
    r._origin = (int(spec.x), int(spec.y))
    r.level = lv
    r._planar_ok = r.is_exr and lv == 0 and r._tile_h == 0 and r.attributes.get("parts", 1) == 1
    if lv > 0 or not r.is_exr:
        r.width, r.height = int(spec.width), int(spec.height)
    if not r.is_exr:
        r.attributes = {"format": inp.format_name()}
        r.whole_bytes = r.width * r.height * len(names) * 4
        if r.pixel_type == "uint":
            fmt = str(spec.format)
            r.bit_depth = {"uint8": 8, "uint16": 16, "uint32": 32}.get(fmt, 8)
            r.transfer = _transfer_of(spec)
    if r.width < 1 or r.height < 1:
        raise InputError(f"{path}: empty image ({r.width}×{r.height} pixels)")


def _transfer_of(spec) -> str | None:
    """The transfer function of an integer image from OpenImageIO's header.

    ``oiio:ColorSpace`` names it (``srgb_rec709_scene``, ``sRGB`` → sRGB; ``linear`` /
    ``lin_*`` → linear); ``oiio:Gamma`` gives a power law; an integer image that says
    nothing is taken as sRGB, as PNG and JPEG files are by default (PNG spec, sRGB chunk
    absent; JFIF).
    """
    cs = str(spec.getattribute("oiio:ColorSpace") or "").lower()
    gamma = spec.getattribute("oiio:Gamma")
    if "srgb" in cs:
        return "sRGB"
    if cs.startswith("lin") or "linear" in cs:
        return None
    if gamma:
        g = float(gamma)
        return None if abs(g - 1.0) < 1e-6 else f"gamma {g:g}"
    return "sRGB"


def decode_transfer(planes: list[np.ndarray], transfer: str | None) -> list[np.ndarray]:
    """Linear values of code values in [0, 1] under ``transfer`` (colour-science's CCTFs)."""
    if transfer is None:
        return planes
    import colour

    if transfer == "sRGB":
        return [np.asarray(colour.cctf_decoding(p, function="sRGB"), np.float32) for p in planes]
    g = float(transfer.split()[1])
    return [np.asarray(np.power(np.clip(p, 0, None), g), np.float32) for p in planes]


def count_levels(path: str, part: int = 0) -> int:
    """Number of resolution (mip) levels of ``part`` of an image file (1 if not mip-mapped)."""
    oiio = _oiio()
    with _captured_fds():
        inp = oiio.ImageInput.open(path)
        if inp is None:
            return 1
        try:
            count = 0
            while inp.seek_subimage(int(part), count):
                count += 1
        finally:
            inp.close()
    return max(count, 1)


def open_image(
    path: str,
    *,
    layer: str | None = None,
    part: int | str | None = None,
    level: int | None = None,
    max_pixels: int = DEFAULT_MAX_PIXELS,
) -> ImageReader:
    """Open an environment map and read its header; pixels come later.

    Parameters are those of :func:`read_image`.  Every check that needs only
    the header (the file exists and is readable, is an image, has usable
    channels, the part and level exist, the size is within ``max_pixels``)
    is made here, before any pixel is decoded.

    Raises
    ------
    InputError
        With a one-line message naming the file and the problem.
    UsageError
        For an option that does not apply (``--part`` on a non-EXR file).
    """
    size = _check_readable(path)
    with open(path, "rb") as f:
        magic = f.read(4)
    r = ImageReader(path, size)
    try:
        if magic == _EXR_MAGIC:
            _exr_header(r, layer, part, level, max_pixels)
        else:
            if path.lower().endswith(".exr"):
                raise InputError(f"{path}: named .exr but is not an OpenEXR file")
            if part is not None:
                raise UsageError(f"{path}: --part applies to multi-part OpenEXR files only")
            if layer:
                raise UsageError(f"{path}: --layer applies to OpenEXR files only")
            oiio = _oiio()
            with _captured_fds():
                inp = oiio.ImageInput.open(path)
                err = "" if inp is not None else oiio.geterror()
            if inp is None:
                raise InputError(
                    f"{path}: not an image format shbake can read{_fold(err, '', path)}"
                )
            spec = inp.spec()
            inp.close()
            _too_big(path, int(spec.width), int(spec.height), max_pixels)
            _oiio_header(r, level)
            _too_big(path, r.width, r.height, max_pixels)
    except BaseException:
        r.close()
        raise
    return r


def read_image(
    path: str,
    *,
    layer: str | None = None,
    part: int | str | None = None,
    level: int | None = None,
    max_pixels: int = DEFAULT_MAX_PIXELS,
) -> ImageData:
    """Read an environment map as channel planes.

    Parameters
    ----------
    path : str
        An OpenEXR file, a Radiance ``.hdr``, or any float format OpenImageIO reads.
    layer : str, optional
        Layer prefix (``"diffuse"`` picks ``diffuse.R``, ``diffuse.G``, ``diffuse.B``).
    part : int or str, optional
        Part of a multi-part EXR, by index or name (default: the first).
    level : int, optional
        Resolution level of a tiled, mip-mapped file (default 0, the full size).
    max_pixels : int
        Refuse images declaring more pixels than this, before decoding.

    Returns
    -------
    ImageData
        R, G, B planes (in that order) or a single Y plane, in the file's pixel
        type (half, float; integer formats come as float32).  The map is the
        EXR data window.

    Raises
    ------
    InputError
        With a one-line message naming the file and the problem.
    """
    with open_image(path, layer=layer, part=part, level=level, max_pixels=max_pixels) as r:
        return r.read_all()


def write_image(
    path: str,
    pixels: np.ndarray,
    *,
    channels: list[str] | None = None,
    envmap: str | None = None,
    chromaticities: tuple[float, ...] | None = None,
    half: bool = False,
) -> None:
    """Write an ``(H, W, C)`` float image atomically.

    ``.exr`` files are written with the OpenEXR bindings (ZIP compression,
    float or half pixels, ``envmap`` and ``chromaticities`` attributes);
    other extensions (``.png``, ``.hdr``, ``.tif``) with OpenImageIO.  The
    file appears under ``path`` only once complete.
    """
    a = np.asarray(pixels)
    if a.ndim == 2:
        a = a[:, :, None]
    names = channels or (["R", "G", "B"] if a.shape[2] == 3 else ["Y"] if a.shape[2] == 1 else None)
    if names is None or len(names) != a.shape[2]:
        raise ValueError(f"channel names {channels} do not fit {a.shape[2]} channels")
    from shbake.io.atomic import atomic_path  # (its imports: only when a file is written)

    try:
        with atomic_path(path) as tmp:
            if path.lower().endswith(".exr"):
                _write_exr(tmp, a, names, envmap, chromaticities, half)
            else:
                _write_oiio(tmp, a, names)
    except OutputError:
        raise
    except OSError as e:
        raise OutputError(f"{path}: cannot write ({e.strerror or e})") from None
    except RuntimeError as e:  # the OpenEXR bindings report I/O failures so
        raise OutputError(f"{path}: cannot write{_fold(str(e), '', path)}") from None


def _write_exr(tmp, a, names, envmap, chromaticities, half):
    import OpenEXR

    dtype = np.float16 if half else np.float32
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    if envmap == "latlong":
        header["envmap"] = OpenEXR.ENVMAP_LATLONG
    elif envmap == "cube":
        header["envmap"] = OpenEXR.ENVMAP_CUBE
    if chromaticities is not None:
        header["chromaticities"] = tuple(float(v) for v in chromaticities)
    chans = {n: np.ascontiguousarray(a[:, :, i].astype(dtype)) for i, n in enumerate(names)}
    with _captured_fds():
        OpenEXR.File(header, chans).write(tmp)


def _write_oiio(tmp, a, names):
    import OpenImageIO as oiio

    out = oiio.ImageOutput.create(tmp)
    if out is None:
        raise OutputError(f"{tmp}: no image writer for this file extension")
    is_8bit = tmp.lower().endswith((".png", ".jpg", ".jpeg"))
    fmt = "uint8" if is_8bit else "float"
    spec = oiio.ImageSpec(a.shape[1], a.shape[0], a.shape[2], fmt)
    spec.channelnames = tuple(names)
    if not out.open(tmp, spec):
        raise OutputError(f"{tmp}: {out.geterror()}")
    data = a.astype(np.float32)
    if is_8bit:
        data = np.clip(np.rint(data * 255.0), 0, 255).astype(np.uint8)
    ok = out.write_image(np.ascontiguousarray(data))
    out.close()
    if not ok:
        raise OutputError(f"{tmp}: {out.geterror()}")
