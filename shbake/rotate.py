"""Rotating a coefficient set and recording it: what ``shbake rotate`` runs.

:func:`rotate_set` turns the environment of a
:class:`~shbake.io.coeffs.CoeffSet` by a 3×3 matrix ``R`` (active: the new
radiance at ``d`` is the old one at ``Rᵀd``, :mod:`shbake.conventions`),
radiance, irradiance and any disk lights together, and records the total rotation (composed
with any earlier one) in the ``rotation`` section: the matrix, a quaternion
and the convention.  The band matrices are :mod:`shbake.core.rotation`'s
(Ivanic & Ruedenberg 1996, with the 1998 errata; a closed form about +y).
"""

from __future__ import annotations

import copy
import math
import re
import warnings

import numpy as np

from shbake.core import rotation as rot
from shbake.core.lights import rotate_lights
from shbake.errors import UsageError
from shbake.io.coeffs import CoeffSet, read_rotation, unknown_sections
from shbake.lights import read_lights

__all__ = [
    "rotate_set",
    "to_frame",
    "rotation_from_options",
    "rotation_record",
    "rotation_summary",
    "rotation_angle_deg",
]


def rotation_record(total: np.ndarray) -> dict:
    """The ``rotation`` section of a total rotation (or mirror) ``total``."""
    mirror = bool(np.linalg.det(total) < 0)
    proper = -total if mirror else total
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", rot.NonOrthonormalWarning)
        q = rot.matrix_to_quaternion(proper)
    rec = {
        "matrix": [[float(v) + 0.0 for v in row] for row in total],
        "quaternion": [float(v) + 0.0 for v in q],
        "convention": "active: new L(d) = old L(R^T d); quaternion (w, x, y, z)",
    }
    if mirror:
        rec["mirror"] = True
        rec["convention"] += "; matrix = -(rotation of quaternion)"
    return rec


def rotation_angle_deg(r: np.ndarray) -> float:
    """The rotation angle of ``r`` in degrees (of ``-r`` for a mirror)."""
    proper = -r if np.linalg.det(r) < 0 else r
    return math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(proper) - 1) / 2))))


def rotation_summary(before: CoeffSet, after: CoeffSet, r: np.ndarray, desc: str) -> str:
    """``"rotated order 3 (3 channels) by yaw 90 deg about +y: 90 deg (total rotation now
    180 deg)"``: what was applied, and the total after composing with an earlier rotation."""
    text = (
        f"rotated order {before.order} ({len(before.channels)} channels) by {desc}: "
        f"{rotation_angle_deg(r):.6g} deg"
    )
    if "rotation" in before.extra:
        total = np.array(after.extra["rotation"]["matrix"])
        text += f" (total rotation now {rotation_angle_deg(total):.6g} deg)"
    return text


def rotate_set(
    cs: CoeffSet,
    r: np.ndarray,
    *,
    yaw: float | None = None,
    allow_mirror: bool = False,
    where: str = "coeffs.json",
) -> CoeffSet:
    """``cs`` rotated by ``r`` (3×3), its ``rotation`` section the composed total.

    ``yaw`` (radians about +y; ``r`` must be that rotation) takes the
    closed-form fast path.  Mirrors (det −1) need ``allow_mirror`` and are
    applied exactly (parity ``(-1)^l``).  ``cs`` is not changed.
    """
    r = np.asarray(r, dtype=np.float64)
    old = read_rotation(cs, where)
    unknown = unknown_sections(cs)
    if unknown:
        warnings.warn(
            f"{where}: kept the sections {', '.join(unknown)} as they are (written by a newer "
            "shbake?); this version cannot rotate them",
            stacklevel=2,
        )
    if yaw is not None:
        bands = rot.up_rotation_band_matrices(yaw, cs.order)
    else:
        bands = rot.rotation_band_matrices(r, cs.order, allow_mirror=allow_mirror)
    out = copy.copy(cs)
    out.extra = dict(cs.extra)
    out.radiance = rot.apply_band_matrices(cs.radiance, bands)
    out.irradiance = rot.apply_band_matrices(cs.irradiance, bands)
    out.extra["rotation"] = rotation_record(r if old is None else r @ old)
    lights = read_lights(cs, where)
    if lights:  # a light at d moves to R d
        out.extra["lights"] = [li.record() for li in rotate_lights(lights, r)]
    ring = cs.extra.get("ringing")
    if isinstance(ring, dict) and isinstance(ring.get("direction"), list):
        # the minimum of E(R^T d) is at R d (shbake.render.ringing_record)
        d = r @ np.asarray(ring["direction"], dtype=np.float64)
        out.extra["ringing"] = {**ring, "direction": [float(v) for v in d]}
    return out


def to_frame(cs: CoeffSet, name: str, where: str = "coeffs.json") -> tuple[CoeffSet, np.ndarray]:
    """``cs`` expressed in the client frame ``name`` (:mod:`shbake.core.frames`), and the
    matrix applied.

    The frame the file is already in (``conventions["frame"]``, recorded by an
    earlier ``to_frame``) is undone first, so converting twice never rotates
    twice; the new frame is recorded in ``conventions["frame"]``.
    """
    from shbake.conventions import frame_name, frame_record
    from shbake.core.frames import FRAME_DOCS, frame_matrix

    current = frame_name(cs.conventions)
    r = frame_matrix(name) @ frame_matrix(current).T
    out = rotate_set(cs, r, allow_mirror=True, where=where)
    out.conventions = dict(cs.conventions)
    out.conventions["frame"] = frame_record(name, FRAME_DOCS[name][1])
    return out, r


def _numbers(text: str, count: int, what: str) -> list[float]:
    parts = [p for p in re.split(r"[,\s;]+", text.strip().strip("[]()")) if p]
    if len(parts) != count:
        raise UsageError(f"{what} needs {count} numbers separated by commas, got {text!r}")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise UsageError(f"{what}: {text!r} is not a list of numbers") from None
    if not all(math.isfinite(v) for v in values):
        raise UsageError(f"{what}: values must be finite, got {text!r}")
    return values


def _finite(value: float, what: str) -> float:
    if not math.isfinite(value):
        raise UsageError(f"{what} must be a finite number of degrees")
    return value


def rotation_from_options(
    yaw, euler, extrinsic, quaternion, axis_angle, matrix, to_frame, allow_mirror
):
    """The rotation ``shbake rotate``'s options describe: ``(R 3×3, yaw radians or None,
    description, mirror_ok)``.  Exactly one of ``yaw`` (degrees), ``euler`` (order and
    three degrees), ``quaternion`` (text w,x,y,z), ``axis_angle`` (text x,y,z and degrees),
    ``matrix`` (text of 9 numbers, projected to the nearest rotation with a warning) or
    ``to_frame`` (a :mod:`shbake.core.frames` preset) is given; UsageError otherwise."""
    from shbake.core import rotation as rot

    given = {
        "--yaw": yaw is not None,
        "--euler": euler is not None,
        "--quaternion": quaternion is not None,
        "--axis-angle": axis_angle is not None,
        "--matrix": matrix is not None,
        "--to-frame": to_frame is not None,
    }
    chosen = [k for k, v in given.items() if v]
    if len(chosen) != 1:
        listed = ", ".join(given)
        if not chosen:
            raise UsageError(f"give exactly one rotation ({listed})")
        raise UsageError(f"give exactly one rotation, got {' and '.join(chosen)}")
    if extrinsic and euler is None:
        raise UsageError("--extrinsic only applies to --euler")

    yaw_rad = None
    mirror_ok = allow_mirror
    if yaw is not None:
        yaw_rad = math.radians(_finite(yaw, "--yaw"))
        r = rot.axis_angle_to_matrix(np.array([0.0, 1.0, 0.0]), yaw_rad)
        desc = f"yaw {yaw:g} deg about +y"
    elif euler is not None:
        order, a1, a2, a3 = euler
        for a in (a1, a2, a3):
            _finite(a, "--euler angle")
        try:
            r = rot.euler_to_matrix(order, (a1, a2, a3), intrinsic=not extrinsic, degrees=True)
        except ValueError as e:
            raise UsageError(f"--euler: {e}") from None
        kind = "extrinsic" if extrinsic else "intrinsic"
        desc = f"Euler {order.upper()} ({kind}) {a1:g}, {a2:g}, {a3:g} deg"
    elif quaternion is not None:
        q = _numbers(quaternion, 4, "--quaternion")
        try:
            r = rot.quaternion_to_matrix(np.array(q))
        except ValueError as e:
            raise UsageError(f"--quaternion: {e}") from None
        desc = "quaternion (w,x,y,z) = " + ", ".join(f"{v:g}" for v in q)
    elif axis_angle is not None:
        axis_text, deg = axis_angle
        axis = _numbers(axis_text, 3, "--axis-angle axis")
        try:
            r = rot.axis_angle_to_matrix(np.array(axis), math.radians(_finite(deg, "--axis-angle")))
        except ValueError as e:
            raise UsageError(f"--axis-angle: {e}") from None
        desc = f"{deg:g} deg about ({', '.join(f'{v:g}' for v in axis)})"
    elif matrix is not None:
        m = np.array(_numbers(matrix, 9, "--matrix")).reshape(3, 3)
        try:
            r, dev = rot.nearest_rotation(m)
        except ValueError as e:
            raise UsageError(f"--matrix: {e}") from None
        if float(dev) > rot.ORTHONORMAL_TOL:
            warnings.warn(
                f"--matrix is not orthonormal (|R^T R - I|_F = {float(dev):.3g}); "
                "using the nearest rotation (polar decomposition)",
                rot.NonOrthonormalWarning,
                stacklevel=2,
            )
        desc = "matrix"
    else:
        from shbake.core.frames import frame_matrix

        r = frame_matrix(to_frame)
        mirror_ok = True  # presets are exact signed permutations, mirrors by design
        desc = f"to frame {to_frame!r}"
    if np.linalg.det(r) < 0:
        if not mirror_ok:
            raise UsageError(
                "the matrix is a reflection (det -1); pass --allow-mirror to apply it "
                "(band l then gets the parity factor (-1)^l)"
            )
        desc += " (mirror)"
    return r, yaw_rad, desc, mirror_ok
