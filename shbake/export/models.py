"""Few-number irradiance models as exports: GLSL/HLSL functions and a JSON of their numbers.

``shbake export --model l1|hazel|zh3|zh3-hallucinated --format glsl|hlsl|json``
writes the model of :mod:`shbake.core.models` fitted to the file's radiance
(in the shader's ``--to-frame``; any disk lights are added exactly, as in
:mod:`shbake.export.shaders`).  The shader reproduces
:func:`shbake.core.models.model_irradiance` in float32:

``l1``
    ``E = c0 + n.x vx + n.y vy + n.z vz`` (per channel: ``c0 = E00 Y00``,
    ``v = K1 d_E`` with ``d = (-c11, -c1-1, c10)``, ``K1 = ½√(3/π)``).
``zh3``, ``zh3-hallucinated``
    the ``l1`` terms plus ``z · √(5/4π) (1.5 t² − 0.5)``, ``t = n·a``, with the
    shared axis ``a`` and the zonal coefficient ``z`` (fitted, or from L1 alone).
``hazel``
    per channel ``π R0 (a + (1-a)(p+1) q^p)``, ``q = clamp(½(1 + n·R̂1), 0, 1)``.
"""

from __future__ import annotations

import json
import math

import numpy as np

from shbake.core import models as M
from shbake.export._common import fmt_float32, frame_change_matrix, in_frame
from shbake.export._lights import export_lights, lights_in_frame

__all__ = ["MODEL_FORMATS", "model_constants", "export_model"]

#: Formats that take ``--model`` other than ``sh``.
MODEL_FORMATS = ("glsl", "hlsl", "json")


def model_constants(cs, model: str, frame: str = "shbake") -> tuple[dict, dict]:
    """``(parameters, shader constants)`` of ``model`` fitted to ``cs`` in ``frame``."""
    rad = in_frame(np.asarray(cs.radiance, dtype=np.float64), frame)
    lum = cs_luminance(cs)
    params = M.MODELS[model].fit(rad, lum)
    k = {}
    if model in ("l1", "zh3", "zh3-hallucinated"):
        e1 = np.asarray(params["irradiance"], dtype=np.float64)
        k["c0"] = e1[0] * M._Y00
        v = M._K1 * M._l1_vector(e1)  # (C, 3)
        k["vx"], k["vy"], k["vz"] = v[:, 0], v[:, 1], v[:, 2]
        if model != "l1":
            axis = M.zh3_axis(e1, params["luminance"])
            zonal = (
                np.asarray(params["zonal"], dtype=np.float64)
                if model == "zh3"
                else M._hallucinated_zonal(e1, axis)
            )
            k["axis"] = axis
            k["zonal"] = zonal * M._ZH_EVAL
    elif model == "hazel":
        r0 = np.asarray(params["R0"], dtype=np.float64)
        r1 = np.asarray(params["R1"], dtype=np.float64).reshape(-1, 3)
        length = np.linalg.norm(r1, axis=1)
        ok = (r0 > 0) & (length > 0)
        t = np.where(ok, np.minimum(length / np.where(ok, r0, 1.0), 1.0), 0.0)
        k["scale"] = math.pi * r0
        k["a"] = (1.0 - t) / (1.0 + t)
        k["p"] = 1.0 + 2.0 * t
        k["axes"] = r1 / np.where(ok, length, 1.0)[:, None]
    return params, k


def cs_luminance(cs):
    from shbake.core.ringing import luminance_coeffs

    return luminance_coeffs(np.eye(len(cs.channels)), cs.channels)


def export_model(cs, model: str, fmt: str, frame: str = "shbake") -> str:
    """The text of ``model`` as ``fmt`` (glsl, hlsl or json), in ``frame``."""
    params, k = model_constants(cs, model, frame)
    m = M.MODELS[model]
    lights = lights_in_frame(export_lights(cs, fmt), frame_change_matrix(frame))
    if fmt == "json":
        doc = {
            "generator": "shbake export --format json",
            "model": model,
            "summary": m.summary,
            "reference": m.reference,
            "stored_numbers": m.stored(len(cs.channels), cs.order),
            "channels": list(cs.channels),
            "frame": frame,
            "quantity": "irradiance E (W/m^2 for radiance in W/m^2/sr); a white Lambertian "
            "surface shows E/pi",
            "parameters": params,
            "lights": [li.record() for li in lights],
        }
        return json.dumps(doc, indent=1, sort_keys=True, allow_nan=False) + "\n"
    return _shader(model, k, lights, fmt, frame)


def _shader(model: str, k: dict, lights, lang: str, frame: str) -> str:
    from shbake.export.shaders import disk_helper, light_lines

    vec = "vec3" if lang == "glsl" else "float3"
    f = fmt_float32

    def lit(v) -> str:
        return f"{vec}({', '.join(f(float(x)) for x in np.ravel(v))})"

    lines = [
        f"// shbake export --format {lang} --model {model}: irradiance E(n) of the "
        f"'{model}' model ({M.MODELS[model].reference}),",
        f"// frame '{frame}'; n must be unit length.  A Lambertian surface of albedo rho "
        "shows rho * E / pi.",
    ]
    if lights:
        lines += disk_helper(lang)
    lines += [f"{vec} shIrradiance({vec} n)", "{"]
    if model == "hazel":
        lines += [
            f"    {vec} q = clamp(0.5 * (1.0 + {vec}(dot(n, {lit(k['axes'][0])}), "
            f"dot(n, {lit(k['axes'][1])}), dot(n, {lit(k['axes'][2])}))), 0.0, 1.0);",
            f"    {vec} a = {lit(k['a'])};",
            f"    {vec} p = {lit(k['p'])};",
            f"    {vec} e = {lit(k['scale'])} * (a + (1.0 - a) * (p + 1.0) * pow(q, p));",
        ]
    else:
        lines += [
            f"    {vec} e = {lit(k['c0'])} + n.x * {lit(k['vx'])} + n.y * {lit(k['vy'])}"
            f" + n.z * {lit(k['vz'])};",
        ]
        if "axis" in k:
            lines += [
                f"    float t = dot(n, {lit(k['axis'])});",
                f"    e += (1.5 * t * t - 0.5) * {lit(k['zonal'])};",
            ]
    lines += light_lines(lights, lang)
    lines += ["    return e;", "}"]
    return "\n".join(lines) + "\n"
