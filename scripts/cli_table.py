"""Print the vocabulary table of docs/cli.md from the commands themselves.

    python scripts/cli_table.py                    # print the table
    python scripts/cli_table.py --write docs/cli.md  # replace the file's table with it

One row per option name, with every command that takes it.  Where the value
or the meaning (the help text) differs between commands, each one is listed
with its commands (``project``, ``render-irradiance``: ...), so the table never
shows one command's wording for another's option.  The table runs from the
line ``| option | value | meaning | commands |`` to the end of docs/cli.md.
"""

from __future__ import annotations

import sys

import click

from shbake.cli import COMMANDS, _group

HEADER = "| option | value | meaning | commands |"


def _value(p: click.Option) -> str:
    """What the option takes: nothing for a switch, its choices, its metavar or type."""
    if p.is_flag:
        return ""
    t = p.type
    if p.metavar:
        return p.metavar
    if isinstance(t, click.Choice):
        return "|".join(str(c) for c in t.choices)
    if isinstance(t, click.IntRange):
        if t.max is None:
            return f"INTEGER ≥ {t.min}" if t.min is not None else "INTEGER"
        return f"INTEGER {t.min}..{t.max}"
    return t.name.upper()


def _cell(text: str) -> str:
    return " ".join(text.split()).replace("|", "\\|")


def _by_command(values: dict[str, list[str]]) -> str:
    """``text`` when every command agrees; else ``cmd, cmd: text<br>cmd: text``."""
    if len(values) == 1:
        return _cell(next(iter(values)))
    return "<br>".join(
        f"{', '.join(f'`{c}`' for c in cmds)}: {_cell(text) or '(a switch)'}"
        for text, cmds in values.items()
    )


def rows() -> dict[str, dict]:
    """Option name -> its spellings, and each value and meaning with the commands using it."""
    ctx = click.Context(_group)
    out: dict[str, dict] = {}
    for name in sorted(COMMANDS):
        cmd = _group.get_command(ctx, name)
        for p in cmd.params:
            if not isinstance(p, click.Option) or p.hidden:
                continue
            long = max(p.opts, key=len)
            r = out.setdefault(long, {"opts": set(), "values": {}, "helps": {}, "commands": []})
            r["opts"].update(p.opts)
            r["values"].setdefault(_value(p), []).append(name)
            r["helps"].setdefault(" ".join((p.help or "").split()), []).append(name)
            r["commands"].append(name)
    return out


def table() -> str:
    lines = [HEADER, "|---|---|---|---|"]
    table_rows = rows()
    for long in sorted(table_rows, key=lambda k: k.lstrip("-").lower()):
        r = table_rows[long]
        key = ", ".join(f"`{o}`" for o in sorted(r["opts"], key=len))
        used = ", ".join(f"`{c}`" for c in r["commands"])
        lines.append(f"| {key} | {_by_command(r['values'])} | {_by_command(r['helps'])} | {used} |")
    return "\n".join(lines) + "\n"


def write(path: str) -> None:
    """Replace ``path``'s table (from the header line to the end) with :func:`table`."""
    with open(path, encoding="utf-8") as f:
        text = f.read()
    at = text.find(HEADER)
    if at < 0:
        sys.exit(f"{path}: no line {HEADER!r}")
    with open(path, "w", encoding="utf-8") as f:
        f.write(text[:at] + table())


def main(argv: list[str]) -> None:
    if argv[:1] == ["--write"] and len(argv) == 2:
        write(argv[1])
    elif not argv:
        sys.stdout.write(table())
    else:
        sys.exit("usage: python scripts/cli_table.py [--write docs/cli.md]")


if __name__ == "__main__":
    main(sys.argv[1:])
