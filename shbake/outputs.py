"""What a bake writes besides coeffs.json: irradiance maps, previews, verify figures.

``shbake project`` and ``shbake batch`` both call these: :func:`project_outputs`
computes every extra output of a projection *before* anything is written
(so a failure leaves no file), :class:`ProjectOutputs` writes them;
:func:`source_panel` is the source map as a lat-long preview panel, read a
block of rows at a time for a streamed map (:func:`shbake.source.traverse`),
so a preview costs no more memory than the projection.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from shbake.errors import UsageError
from shbake.settings import MapSize, PixelPolicy, ReadOptions, parse_map_size
from shbake.source import open_envmap, traverse

__all__ = [
    "ProjectOutputs",
    "check_project_outputs",
    "project_outputs",
    "preview_panels",
    "source_panel",
    "map_size_for",
]

#: Irradiance map of ``project --irradiance-map`` when no size is given.
DEFAULT_LATLONG_MAP = MapSize(width=128, height=64)
DEFAULT_CUBE_MAP = MapSize(cube=32)


class ProjectOutputs:
    """What ``project`` writes besides coeffs.json, computed before anything is written."""

    def __init__(self):
        self.map = None  # (path, kwargs, pixels)
        self.preview = None  # (path, panels, chromaticities, labels, quantities)
        self.report = None
        self.remedies = None  # measured remedies of ringing (text), or None
        self.verify = None
        self.where = ""

    def summary(self) -> str:
        from shbake.render import ringing_summary

        return "; " + ringing_summary(self.report) if self.report else ""

    def write(self) -> None:
        from shbake import preview as pv
        from shbake.render import write_map

        if self.map is not None:
            path, kw, pixels = self.map
            write_map(path, pixels=pixels, **kw)
        if self.preview is not None:
            path, panels, chroma, labels, quantities = self.preview
            pv.write_preview(
                path, panels, chromaticities=chroma, labels=labels, quantities=quantities
            )


def check_project_outputs(irradiance_map, map_size, preview) -> None:
    """Usage checks of project's output options, before any work."""
    from shbake.render import preview_path_ok

    if irradiance_map is not None and not irradiance_map.lower().endswith(".exr"):
        raise UsageError(f"{irradiance_map}: the irradiance map is an OpenEXR file; name it .exr")
    if map_size is not None and irradiance_map is None:
        raise UsageError("--map-size needs --irradiance-map")
    map_size_for("latlong", map_size)
    if preview is not None:
        preview_path_ok(preview)


def map_size_for(layout: str, size=None) -> MapSize:
    """The irradiance map size: ``size`` (``WxH`` or ``cube:N``) if given, else 128×64
    lat-long for a lat-long input and a 32² cube strip for a cube one."""
    if size is not None:
        try:
            got = parse_map_size(size)
        except ValueError as e:
            raise UsageError(f"--map-size: {e}") from None
        if got is not None:
            return got
    return DEFAULT_LATLONG_MAP if layout == "latlong" else DEFAULT_CUBE_MAP


def preview_panels(cs, quantity: str, width: int, window=None, source=None, model="sh") -> list:
    """The lat-long panels of a preview: the source panel (if given, :func:`source_panel`)
    beside the rendered quantity, each ``width × width/2``."""
    from shbake.render import render_map

    h = max(1, width // 2)
    rendered, _ = render_map(
        cs, quantity=quantity, width=width, height=h, window=window, model=model
    )
    return [rendered] if source is None else [source, rendered]


def project_outputs(
    res,
    input_path: str,
    *,
    irradiance_map=None,
    map_size=None,
    quantity="irradiance",
    half=False,
    preview=None,
    preview_width=512,
    verify=False,
) -> ProjectOutputs:
    """Compute the map, preview, ringing report and verify figures of a projection.

    ``res`` is :func:`shbake.pipeline.project_file`'s result; the map is read
    again as it was read (its settings) for the preview and for verify.
    Adds a ``verify`` section to ``res.coeffs`` when ``verify``.
    """
    from shbake.lights import read_lights  # here, not at import: it loads core.lights
    from shbake.render import (
        check_pixel_range,
        remedies_for,
        render_map,
        ringing_record,
        ringing_report,
    )

    cs = res.coeffs
    out = ProjectOutputs()
    out.where = input_path
    # the report project_file made of these very coefficients, if it made one
    out.report = res.advice.get("report") or ringing_report(
        cs.irradiance, cs.channels, read_lights(cs)
    )
    cs.extra["ringing"] = ringing_record(out.report)
    out.remedies = remedies_for(cs, out.report, res.advice.get("lights"))
    if irradiance_map is not None:
        spec = map_size_for(res.layout, map_size)
        kw = {"quantity": quantity, **_size_kwargs(spec)}
        pixels, _ = render_map(cs, **kw)
        check_pixel_range(irradiance_map, pixels, half)  # before coeffs.json is written
        out.map = (irradiance_map, {"cs": cs, "half": half, **kw}, pixels)
    if preview is not None or verify:
        from shbake.render import output_chromaticities

        read = dataclasses.replace(res.settings.read, layout=res.layout)
        pixels = res.settings.pixels
        if verify:  # as `shbake verify` runs: a map beyond the budget is read in blocks
            from shbake.verify import attach
            from shbake.verify import verify as run_verify

            out.verify = run_verify(input_path, cs, read=read, pixels=pixels, where=input_path)
            attach(cs, out.verify)
        if preview is not None:
            w, h = preview_width, max(1, preview_width // 2)
            panel, chroma = source_panel(input_path, read, pixels, w, h)
            from shbake.preview import panel_label

            panels = preview_panels(cs, quantity, preview_width, None, panel)
            labels = ["source", panel_label(cs, quantity)]
            out.preview = (
                preview,
                panels,
                [chroma, output_chromaticities(cs)],
                labels,
                ["radiance", quantity],
            )
    return out


def _size_kwargs(spec: MapSize) -> dict:
    if spec.cube is not None:
        return {"cube": spec.cube}
    return {"width": spec.width, "height": spec.height}


def source_panel(
    path: str,
    read: ReadOptions,
    pixels: PixelPolicy,
    width: int,
    height: int,
    *,
    layout_if_fits: str | None = None,
) -> tuple[np.ndarray, tuple | None]:
    """The source map as a lat-long preview panel ``(height, width, C)`` and its chromaticities.

    Every single-image map is read a block of rows at a time (a float64 copy of a
    whole map would cost ~5× its decode): lat-long rows are box-filtered on the
    way (as :func:`shbake.preview.resample_latlong` would), cube faces box-filtered
    as their rows arrive (:func:`_cube_panel`); six face files are decoded whole.
    Non-finite texels become 0.  ``layout_if_fits``: as :func:`shbake.source.open_envmap`.
    """
    from shbake.preview import _box_down, resample_latlong, to_latlong

    pixels = dataclasses.replace(pixels, nonfinite="zero")
    env = open_envmap(path, read, pixels, decode=False, layout_if_fits=layout_if_fits)
    with env:
        if env.planes is not None:  # six face files: decoded by open_envmap
            a = np.stack([np.asarray(p, dtype=np.float64) for p in env.planes], axis=-1)
            return np.nan_to_num(to_latlong(a, env.layout, width, height)), env.chromaticities
        # any size: its float64 copy is what a whole-map panel costs (5x the decode)
        env = dataclasses.replace(env, streamed=True)
        if env.layout != "latlong":
            return np.nan_to_num(_cube_panel(env, width, height)), env.chromaticities
        fy, fx = max(1, env.height // height), max(1, env.width // width)
        blocks = []

        def kernel(start, got):
            planes = got[0][1]
            blk = np.stack([np.asarray(p, dtype=np.float64) for p in planes], axis=-1)
            blocks.append(_box_down(blk, fy, fx))

        traverse(env, kernel, align=fy)
        panel = resample_latlong(np.concatenate(blocks), width, height)
        return np.nan_to_num(panel), env.chromaticities


def _cube_panel(env, width, height):
    """A cube strip or cross as a lat-long panel, a block of rows at a time: each face is
    box-filtered by cube_to_latlong's factor as its rows arrive (row sums, any order), then
    cube_to_latlong samples the small faces."""
    from shbake.pipeline import _cube_rows
    from shbake.preview import cube_to_latlong

    layout, c = env.layout, len(env.channels)
    s = {"cube-strip": env.width, "cross-h": env.width // 4, "cross-v": env.width // 3}[layout]
    f = max(1, s // max(1, height // 2))  # as cube_to_latlong
    n = s // f
    sums = np.zeros((6, n, n, c))

    class _Faces:  # what _cube_rows feeds: rows of a face, in split_cube's orientation
        @staticmethod
        def add_face_rows(face, start, part):
            rows = np.arange(start, start + part[0].shape[0])
            keep = rows < n * f
            if not keep.any():
                return
            blk = np.stack([np.asarray(p, dtype=np.float64)[keep, : n * f] for p in part], -1)
            np.add.at(sums[face], rows[keep] // f, blk.reshape(len(blk), n, f, c).sum(axis=2))

    def kernel(start, blocks):
        if layout == "cube-strip":
            for y0, planes in blocks:
                _Faces.add_face_rows(y0 // s, y0 % s, planes)
        else:
            _cube_rows(_Faces, layout, s, start, blocks[0][1])

    traverse(env, kernel, restart=lambda: sums.fill(0.0))
    faces = sums / (f * f)
    if layout == "cube-strip":  # the strip's own face orientation
        return cube_to_latlong(faces.reshape(6 * n, n, c), layout, width, height)
    return cube_to_latlong(faces, "faces", width, height)  # crosses are split into GL faces
