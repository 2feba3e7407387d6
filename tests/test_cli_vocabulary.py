"""One vocabulary across commands: an option name means one thing everywhere.

Walks every command's options (what `--help` lists) and checks that a
spelling shared by several commands has one kind of value (same click type,
flag or not) and one meaning (the same help text) unless
:data:`PER_COMMAND_MEANINGS` says why not, that docs/cli.md explains those
and its table is what scripts/cli_table.py prints now, that the earlier
spellings of the frames still work, and that `shbake` alone prints the help.
"""

from __future__ import annotations

import importlib.util
import os
import pathlib
import subprocess
import sys

import click
import pytest

from shbake.cli import COMMANDS, _group

#: Spellings whose value differs by command on purpose (said in docs/cli.md): none.
#: (batch names its outputs itself: its switch is --previews, one preview per map, and
#: its hidden --preview is refused naming it, so --preview is a FILE wherever it is.)
DIFFERENT_BY_DESIGN: set[str] = set()

#: Option names whose meaning (help text) differs by command on purpose, and why; docs/cli.md
#: explains each.  Every other name shared by several commands has one help text.
PER_COMMAND_MEANINGS = {
    "--output": "the file a command writes (a coeffs.json, an EXR, an export); batch and "
    "report write many files, so theirs is a folder",
    "--map-size": "the size of the map the command writes, so the default is the command's "
    "(project: from the input's layout; render-irradiance: 256x128); batch names its outputs "
    "itself, so there it also asks for NAME.irradiance.exr",
    "--format": "the format of the file on the other side: written by export, read by import",
    "--to-frame": "the frame the output is in: rotate turns the coefficients into it and "
    "records it, export writes a shader's normals (glsl, hlsl, json only) in it",
    "--window": "project and batch bake with it; render-irradiance replaces the window the "
    "file records (its default) with it",
    "--layout": "verify reads the map as project read it: by default, as coeffs.json records",
    "--layer": "verify reads the map as project read it: by default, as coeffs.json records",
    "--part": "verify reads the map as project read it: by default, as coeffs.json records",
    "--quiet": "what is silenced is the command's own: a summary line; batch's and report's "
    "progress too; verify's table, its output, too",
}

ROOT = pathlib.Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "cli.md"


def _options():
    ctx = click.Context(_group)
    out = {}
    for name in sorted(COMMANDS):
        cmd = _group.get_command(ctx, name)
        for p in cmd.params:
            if isinstance(p, click.Option) and not p.hidden:
                for spelling in p.opts:
                    out.setdefault(spelling, []).append((name, p))
    return out


def _kind(p: click.Option) -> tuple:
    t = p.type
    choices = tuple(t.choices) if isinstance(t, click.Choice) else None
    parser = getattr(t, "parse", None)
    return (type(t).__name__, p.is_flag, getattr(parser, "__qualname__", None), choices)


def test_a_shared_option_has_one_kind_of_value():
    for spelling, uses in _options().items():
        if len(uses) < 2 or spelling in DIFFERENT_BY_DESIGN or spelling in ("-o", "--output"):
            continue
        kinds = {_kind(p)[:3] for _, p in uses}
        assert len(kinds) == 1, (spelling, [(c, _kind(p)) for c, p in uses])


def _by_name():
    """Option name (the longest spelling) -> [(command, option)], as --help lists them."""
    ctx = click.Context(_group)
    out = {}
    for name in sorted(COMMANDS):
        for p in _group.get_command(ctx, name).params:
            if isinstance(p, click.Option) and not p.hidden:
                out.setdefault(max(p.opts, key=len), []).append((name, p))
    return out


def _help(p: click.Option) -> str:
    return " ".join((p.help or "").split())


def test_a_shared_option_means_one_thing():
    """Same name, same help text on every command, but for the names said to differ."""
    names = _by_name()
    for name, uses in names.items():
        if len(uses) < 2:
            continue
        if name in DIFFERENT_BY_DESIGN:
            # a different kind of value on purpose (batch's switch): the commands that take
            # the same kind of value still mean one thing by it
            groups = {}
            for c, p in uses:
                groups.setdefault(_kind(p)[:3], []).append((c, p))
            for same in groups.values():
                assert len({_help(p) for _, p in same}) == 1, (name, same)
            continue
        meanings = {}
        for c, p in uses:
            meanings.setdefault(_help(p), []).append(c)
        if name in PER_COMMAND_MEANINGS:
            assert len(meanings) > 1, f"{name} means one thing now: drop it from the table"
        else:
            assert len(meanings) == 1, f"{name} has {len(meanings)} meanings: {meanings}"
    for name, reason in PER_COMMAND_MEANINGS.items():
        assert reason and len(names.get(name, ())) > 1, f"{name} is not a shared option"


def test_docs_explain_each_meaning_that_differs_and_show_the_current_table():
    text = DOC.read_text(encoding="utf-8")
    prose = text[: text.index("| option | value | meaning | commands |")]
    for name in PER_COMMAND_MEANINGS:
        short = {"--output": "-o/--output", "--format": "-f/--format", "--quiet": "-q/--quiet"}
        assert f"`{short.get(name, name)}" in prose or f" {name}`" in prose, name
    spec = importlib.util.spec_from_file_location("cli_table", ROOT / "scripts" / "cli_table.py")
    cli_table = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli_table)
    table = cli_table.table()
    assert text.endswith(table), "docs/cli.md: run python scripts/cli_table.py --write docs/cli.md"
    # one row per name; where the meaning differs each command's own is shown, not the first's
    rows = [line for line in table.splitlines()[2:]]
    assert len(rows) == len(_by_name())
    out = next(r for r in rows if r.startswith("| `-o`, `--output` |"))
    assert "`batch`: Output folder" in out and "`render-irradiance`: The OpenEXR map" in out
    order = next(r for r in rows if r.startswith("| `--order` |"))
    assert "(1..9)" not in order and "up to 16" in order


def test_the_preview_file_is_one_definition():
    ctx = click.Context(_group)
    a, b = (
        next(p for p in _group.get_command(ctx, c).params if p.name == "preview")
        for c in ("project", "render-irradiance")
    )
    assert _kind(a) == _kind(b) and _help(a) == _help(b) and not a.is_flag


def test_outputs_are_files_except_where_a_command_writes_many():
    for _, p in _options()["--output"]:
        assert p.type.name == "text"  # a path (a file, or batch's and report's folder)


def test_docs_list_every_option_of_every_command():
    text = DOC.read_text(encoding="utf-8")
    missing = [s for s in _options() if s.startswith("--") and f"`{s}" not in text]
    assert not missing, f"docs/cli.md does not describe {missing}"
    for name in COMMANDS:
        assert f"`{name}`" in text


def test_shbake_alone_prints_the_help():
    r = subprocess.run([sys.executable, "-m", "shbake"], capture_output=True, text=True)
    assert r.returncode == 0 and "Usage: shbake" in r.stdout and "project" in r.stdout


def test_frames_one_spelling_per_meaning_and_the_earlier_one_hidden():
    """--to-frame: the frame the output is in (rotate, export); --from-frame: the frame the input
    is in (import); --frame, the earlier spelling of export's and import's, is hidden."""
    from shbake.cli.options import FrameChoice
    from shbake.conventions import FRAME_NAMES

    ctx = click.Context(_group)
    want = {"rotate": "--to-frame", "export": "--to-frame", "import": "--from-frame"}
    for name, spelling in want.items():
        params = {o: p for p in _group.get_command(ctx, name).params for o in p.opts}
        shown = params[spelling]
        assert not shown.hidden and isinstance(shown.type, FrameChoice)
        assert shown.type.choices == FRAME_NAMES
        if name != "rotate":
            assert params["--frame"].hidden and isinstance(params["--frame"].type, FrameChoice)
        frames = {o for o, p in params.items() if "frame" in o and not p.hidden}
        assert frames == {spelling}, (name, frames)


def _shbake(*args, stdin=None):
    return subprocess.run(
        [sys.executable, "-m", "shbake", *map(str, args)], capture_output=True, text=True,
        input=stdin,
    )  # fmt: skip


@pytest.fixture(scope="module")
def coeffs_json(tmp_path_factory):
    from conftest import asset

    path = tmp_path_factory.mktemp("c") / "c.json"
    r = _shbake("project", asset("soft_latlong.exr"), "-o", path, "-q")
    assert r.returncode == 0, r.stderr
    return path


@pytest.mark.parametrize(
    "args, says",
    [
        (["--preview", "P.png", "--half"], "--half needs -o OUT.exr"),
        (["--preview", "P.png", "--map-size", "8x4"], "--map-size needs -o OUT.exr"),
        (["--preview", "P.png", "--width", "8"], "--width/--height/--cube needs -o OUT.exr"),
        (["-o", "M.exr", "--preview-width", "64"], "--preview-width needs --preview"),
        (["-o", "M.exr", "--preview-source", "S.exr"], "--preview-source needs --preview"),
    ],
)
def test_render_an_option_that_would_do_nothing_is_an_error(tmp_path, coeffs_json, args, says):
    args = [tmp_path / a if a[0].isupper() else a for a in args]
    r = _shbake("render-irradiance", coeffs_json, *args)
    assert r.returncode == 2 and r.stderr.strip().startswith(f"shbake: error: {says}"), r.stderr
    assert len(r.stderr.splitlines()) == 1 and os.listdir(tmp_path) == []
