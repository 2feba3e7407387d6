"""Planning a batch: which maps (:func:`expand_pattern` for a glob,
:func:`read_manifest` for a JSON-lines manifest), what each one's outputs are
called (its path below a base folder, :data:`SUFFIXES`, :func:`output_paths`),
and the resulting list of :class:`Job` (:func:`plan_jobs`).
"""

from __future__ import annotations

import glob
import json
import os
import posixpath
import sys
from dataclasses import dataclass, field

from shbake.batch.storage import _fs, _is_remote, _join, _local
from shbake.errors import InputError, UsageError
from shbake.settings import BakeSettings, OutputOptions, split_options

#: Output kinds and the suffix that replaces the input's extension.
SUFFIXES = {
    "coeffs": ".coeffs.json",
    "irradiance_map": ".irradiance.exr",
    "preview": ".preview.png",
}


def output_paths(output_dir: str, name: str, options: OutputOptions | None = None) -> dict:
    """Paths of a job's outputs: ``coeffs`` always, the others when requested."""
    o = options or OutputOptions()
    out = {"coeffs": _join(output_dir, name + SUFFIXES["coeffs"])}
    if o.irradiance_map is not None:
        out["irradiance_map"] = _join(output_dir, name + SUFFIXES["irradiance_map"])
    if o.preview:
        out["preview"] = _join(output_dir, name + SUFFIXES["preview"])
    return out


@dataclass
class Job:
    """One map to bake: where it is, the output name, its settings and outputs."""

    input: str  # as given (local path or URL; a {face} pattern for six faces)
    name: str  # output stem relative to output_dir, "/"-separated, no suffix
    output_dir: str
    settings: BakeSettings = field(default_factory=BakeSettings)
    output_options: OutputOptions = field(default_factory=OutputOptions)
    notes: tuple = ()  # for the log (a deprecated manifest key...)

    @property
    def outputs(self) -> dict:
        return output_paths(self.output_dir, self.name, self.output_options)


def _stem(rel: str) -> str:
    """``a/b.exr`` -> ``a/b``; ``a/sky_{face}.exr`` -> ``a/sky``."""
    rel = rel.replace(os.sep, "/")
    head, tail = posixpath.split(rel)
    base, ext = posixpath.splitext(tail)
    if "{face}" in base:
        base = base.replace("{face}", "").strip("_-. ") or "faces"
    return posixpath.join(head, base) if head else base


def _name_for(path: str, base: str | None) -> str:
    p = _local(path)
    if _is_remote(p):
        fp = _fs(p)[1]
        b = (_fs(base)[1] if base else posixpath.dirname(fp)).rstrip("/") + "/"
        rel = fp[len(b) :] if fp.startswith(b) else posixpath.basename(fp)
        return _stem(rel)
    b = os.path.abspath(_local(base) if base else os.path.dirname(p) or ".")
    ap = os.path.abspath(p)
    rel = os.path.relpath(ap, b)
    if rel.startswith(os.pardir + os.sep) or rel == os.pardir or os.path.isabs(rel):
        rel = os.path.basename(ap)
    return _stem(rel)


def _fixed_prefix(parts: list[str]) -> list[str]:
    """The leading path components without glob magic (``* ? [``)."""
    fixed = []
    for part in parts:
        if glob.has_magic(part):
            break
        fixed.append(part)
    return fixed


def expand_pattern(pattern: str) -> tuple[str, list[str]]:
    """Expand a glob (``**`` recursive) into ``(base, sorted paths)``.

    The base is the glob's fixed prefix: the leading path components without
    ``* ? [``; for a plain file name, its folder.  ``file://`` and fsspec URLs
    are globbed on their file system and returned as URLs.
    """
    if _is_remote(pattern):
        fs, path = _fs(pattern)
        parts = path.split("/")
        fixed = _fixed_prefix(parts)
        if len(fixed) == len(parts):  # no magic: one file
            found = [path] if fs.isfile(path) or "{face}" in path else []
            fixed = fixed[:-1]
        else:
            found = [p for p in fs.glob(path) if fs.isfile(p)]
        return fs.unstrip_protocol("/".join(fixed) or "/"), sorted(
            fs.unstrip_protocol(p) for p in found
        )
    local = _local(pattern)
    parts = local.split(os.sep)
    fixed = _fixed_prefix(parts)
    if len(fixed) == len(parts):  # no magic: one file
        base = os.path.dirname(local) or "."
        return base, [local] if os.path.exists(local) or "{face}" in local else []
    base = os.sep.join(fixed) or (os.sep if local.startswith(os.sep) else ".")
    found = sorted(p for p in glob.glob(local, recursive=True) if os.path.isfile(p))
    return base, found


def read_manifest(path: str) -> tuple[str, list[dict]]:
    """Read a JSON-lines manifest: one object per line with ``input`` and options.

    Relative inputs are resolved against the manifest's folder, which is
    also the base of the output names.  An entry may give ``output``, the
    output stem relative to the output folder.  Blank lines are skipped.
    Keys are the option names, ``-`` or ``_`` alike (``map_size`` is
    ``irradiance_map``); ``previews`` asks for the preview, ``preview`` too,
    with a deprecation note for the log (``notes``).  Returns ``(base, entries)``.
    """
    if path == "-":
        text, base = sys.stdin.read(), "."
    else:
        p = _local(path)
        try:
            if _is_remote(p):
                fs, fp = _fs(p)
                text = fs.cat_file(fp).decode("utf-8")
                base = p.rsplit("/", 1)[0]
            else:
                with open(p, encoding="utf-8") as f:
                    text = f.read()
                base = os.path.dirname(p) or "."
        except FileNotFoundError:
            raise InputError(f"{path}: no such manifest file") from None
        except (OSError, UnicodeDecodeError) as e:
            raise InputError(f"{path}: cannot read the manifest ({e})") from None
    entries = []
    for i, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        where = f"{path}, line {i}"
        try:
            d = json.loads(line)
        except json.JSONDecodeError as e:
            raise UsageError(f"{where}: not valid JSON ({e.msg}, column {e.colno})") from None
        if not isinstance(d, dict):
            raise UsageError(f"{where}: each line must be a JSON object")
        inp = d.get("input")
        if not isinstance(inp, str) or not inp:
            raise UsageError(f"{where}: 'input' (a path) is missing")
        out = d.get("output")
        if out is not None and (
            not isinstance(out, str) or not out or out.startswith("/") or ".." in out.split("/")
        ):
            raise UsageError(f"{where}: 'output' must be a relative name without '..'")
        inp_l = _local(inp)
        if not _is_remote(inp_l) and not os.path.isabs(inp_l):
            inp_l = _join(base, inp_l) if _is_remote(base) else os.path.join(base, inp_l)
        entry = {k.replace("-", "_"): v for k, v in d.items()}
        if "preview" in entry:  # batch's word is "previews" (--previews): one a map
            entry = _canonical(entry, where)  # (both keys, with two values: an error)
            entry["notes"] = [
                f"{where}: the manifest key 'preview' is deprecated: write 'previews' "
                "(one NAME.preview.png a map, as --previews)"
            ]
        entry.update(input=inp_l, base=base, where=where)
        entries.append(entry)
    if not entries:
        raise InputError(f"{path}: the manifest lists no jobs")
    return base, entries


def plan_jobs(entries, output_dir: str, defaults: dict | None = None) -> list[Job]:
    """Jobs for ``entries`` (paths, or dicts with ``input`` and per-job options).

    A dict may hold ``base`` (the folder the output names are relative to),
    ``output`` (an explicit output stem) and any option of :func:`bake`;
    options not given come from ``defaults``.  Paths without a base are
    named relative to the common folder of all the plain paths.  Two jobs
    writing the same output are a :class:`UsageError`.
    """
    defaults = _canonical(dict(defaults or {}), "options")
    entries = [e if isinstance(e, dict) else {"input": os.fspath(e)} for e in entries]
    plain = [_local(e["input"]) for e in entries if "base" not in e]
    local = [os.path.dirname(os.path.abspath(p)) for p in plain if not _is_remote(p)]
    remote = [p for p in plain if _is_remote(p)]
    common_local = os.path.commonpath(local) if local else None
    common_remote = None
    if remote:
        fs = _fs(remote[0])[0]
        common_remote = fs.unstrip_protocol(
            posixpath.commonpath([posixpath.dirname(_fs(p)[1]) for p in remote])
        )
    out_dir = _local(os.fspath(output_dir))
    jobs, seen = [], {}
    for e in entries:
        where = e.get("where", e["input"])
        skip = ("input", "base", "output", "where", "notes")
        opts = _canonical({k: v for k, v in e.items() if k not in skip}, where)
        settings, outs = split_options({**defaults, **opts}, where)
        name = e.get("output")
        if name:
            name = name.removesuffix(SUFFIXES["coeffs"]).strip("/")
        else:
            inp = _local(e["input"])
            common = common_remote if _is_remote(inp) else common_local
            name = _name_for(inp, e.get("base", common))
        if name in seen:
            raise UsageError(
                f"{e['input']} and {seen[name]} would both write {name}{SUFFIXES['coeffs']} "
                "(give one an 'output' name in a manifest)"
            )
        seen[name] = e["input"]
        notes = tuple(e.get("notes") or ())
        jobs.append(Job(_local(e["input"]), name, out_dir, settings, outs, notes))
    return jobs


#: Batch's own spellings of options, as their settings names: ``previews`` (one preview a
#: map; ``--previews``) is ``preview``, ``map_size`` (``--map-size``) is ``irradiance_map``.
_SPELLINGS = {"previews": "preview", "map_size": "irradiance_map"}


def _canonical(options: dict, where: str) -> dict:
    """``options`` with batch's spellings (:data:`_SPELLINGS`) as the settings' names; the
    two spellings of one option with different values are a :class:`UsageError`."""
    out = {str(k).replace("-", "_"): v for k, v in options.items()}
    for new, old in _SPELLINGS.items():
        if new in out:
            value = out.pop(new)
            if old in out and out[old] != value:
                raise UsageError(f"{where}: give '{new}' once ('{old}' is the same option)")
            out[old] = value
    return out


def _inside(path: str, folder: str) -> bool:
    """Whether a local ``path`` lies inside ``folder``."""
    if "://" in path or "://" in folder:
        return path.startswith(folder.rstrip("/") + "/")
    p, f = os.path.abspath(path), os.path.abspath(folder)
    return os.path.commonpath([p, f]) == f


def gather_inputs(patterns, manifest: str | None, output_dir: str) -> tuple[list[dict], int]:
    """The job entries of globs and a manifest, and how many files were left out.

    Each pattern is expanded (:func:`expand_pattern`; names relative to its
    fixed prefix); files inside ``output_dir`` (our own outputs) are never
    baked again and are counted instead.  Manifest lines
    (:func:`read_manifest`) follow, with their per-job options.  Raises
    :class:`InputError` for a pattern that matches nothing or when nothing is
    left to bake.
    """
    out = _local(os.fspath(output_dir))
    entries, inside = [], 0
    for pattern in patterns:
        base, found = expand_pattern(pattern)
        if not found:
            raise InputError(f"{pattern}: no such file (or no file matches)")
        for path in found:
            if _inside(path, out):
                inside += 1
                continue
            entries.append({"input": path, "base": base})
    if manifest:
        _, lines = read_manifest(manifest)
        entries += lines
    if not entries:
        raise InputError("no input files to bake")
    return entries, inside
