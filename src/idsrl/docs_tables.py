"""Tables in the docs written by commands: ``idsrl docs-tables [--check] [FILES...]``.

A generated block of a Markdown file is the text between two HTML comments (invisible when
rendered), each on lines of their own::

    <!-- generated: idsrl table docs/results/study --layout final --digits 0 -->

    | algo | dense Hopper-v5 | ... |
    ...

    <!-- end generated -->

The opening comment holds the exact command line that prints the block. It may wrap over
several lines before its ``-->`` (every run of whitespace, line breaks included, reads as
one space); words are split as a POSIX shell splits them, quotes included, and an unquoted
word with ``*``, ``?`` or ``[`` is expanded to the sorted paths it matches, relative to the
repository root, as a shell would (one that matches nothing is an error). ``idsrl
docs-tables`` runs every block's command and writes its output in place of the block, with
a blank line after the opening comment and before the end one (so that Markdown sees the
table as a table); ``--check`` changes nothing, prints a unified diff of every stale block
and exits 1, so that CI fails on a number typed by hand or a run committed without its
tables.

Only this project's own table commands run: ``idsrl table ...`` and ``python
scripts/<name>.py ...`` (both in this process, with the interpreter running this command);
anything else, and any ``--out`` or ``--plot`` (a generated block prints, it writes no file),
is refused with a one-line error. The commands read only committed files (metrics.csv,
config.json, bench JSON, the shipped thresholds), and print no time or path of the machine,
so a fresh clone regenerates every block byte for byte.

Default files: ``README.md`` and every ``docs/results/*/*.md`` (the results READMEs and the
study's ``table.md``); a file without blocks is left alone.
"""

from __future__ import annotations

import contextlib
import difflib
import glob
import io
import os
import re
import runpy
import shlex
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import tyro

from idsrl.core.io import atomic_write_bytes
from idsrl.errors import ConfigError

BEGIN = "<!-- generated:"
END = "<!-- end generated -->"

#: The ``idsrl`` subcommands a generated block may run: those that print a table and write
#: nothing (``train``, ``sweep``, ``bench`` write runs or measure the machine).
IDSRL_COMMANDS = ("table",)

#: Options that would make a block's command write a file.
WRITING_OPTIONS = ("--out", "--plot")

#: The files ``idsrl docs-tables`` reads without FILES (globs relative to the root).
DEFAULT_FILES = ("README.md", "docs/results/*/*.md")

_GLOB = re.compile(r"[*?[]")
#: One shell word as written: unquoted characters, '...' and "..." strings, side by side.
_RAW_WORD = re.compile(r"""(?:[^\s'"\\]|\\.|'[^']*'|"(?:[^"\\]|\\.)*")+""")


class DocsTablesError(ConfigError):
    """A malformed block, a refused command or a command that failed (exit code 2)."""


@dataclass
class DocsTablesArgs:
    """Regenerate the tables of the docs: every block between '<!-- generated: COMMAND -->'
    and '<!-- end generated -->' becomes what COMMAND prints (idsrl table or python
    scripts/<name>.py only); --check changes nothing, prints a diff of every stale block and
    exits 1."""

    files: tyro.conf.Positional[list[Path]] = field(default_factory=list)
    """Markdown files (default: README.md and docs/results/*/*.md)."""
    check: bool = False
    """Change nothing: print a unified diff of every block whose output differs, exit 1."""


@dataclass
class Block:
    """One generated block: where its opening comment starts (1-based line), its command,
    and the span of its content (the text between the two comment lines)."""

    path: Path
    line: int
    command: str
    start: int
    end: int


def find_blocks(path: Path, text: str) -> list[Block]:
    """The generated blocks of ``text`` (the contents of ``path``), in order; raises
    :class:`DocsTablesError` on an unclosed comment, a missing or stray end marker, or a
    block opened inside another."""
    blocks: list[Block] = []
    lines = text.splitlines(keepends=True)
    offsets = [0]
    for line in lines:
        offsets.append(offsets[-1] + len(line))
    i = 0
    open_block: tuple[int, str, int] | None = None  # (line index, command, content start)
    while i < len(lines):
        stripped = lines[i].strip()
        where = f"{path}:{i + 1}"
        if stripped.startswith(BEGIN):
            if open_block is not None:
                raise DocsTablesError(
                    f"{where}: a new {BEGIN!r} before the {END!r} of the block opened at line "
                    f"{open_block[0] + 1}"
                )
            first = i
            comment = stripped[len(BEGIN) :]
            while "-->" not in comment:
                i += 1
                if i == len(lines):
                    raise DocsTablesError(f"{path}:{first + 1}: {BEGIN!r} is never closed by '-->'")
                comment += " " + lines[i].strip()
            command, _, rest = comment.partition("-->")
            if rest.strip():
                raise DocsTablesError(f"{path}:{i + 1}: text after the '-->' of {BEGIN!r}")
            if not command.strip():
                raise DocsTablesError(f"{path}:{first + 1}: {BEGIN!r} names no command")
            open_block = (first, " ".join(command.split()), offsets[i + 1])
        elif stripped == END:
            if open_block is None:
                raise DocsTablesError(f"{where}: {END!r} without a {BEGIN!r} ... '-->' before it")
            first, command, start = open_block
            blocks.append(Block(path, first + 1, command, start, offsets[i]))
            open_block = None
        i += 1
    if open_block is not None:
        raise DocsTablesError(
            f"{path}:{open_block[0] + 1}: the block of `{open_block[1]}` has no {END!r} line "
            "after it"
        )
    return blocks


def parse_command(command: str, root: Path, where: str = "") -> list[str]:
    """The argument vector of a block's command, its globs expanded (relative to ``root``);
    raises :class:`DocsTablesError` for anything but ``idsrl table`` and ``python
    scripts/<name>.py``, and for options that write files."""
    prefix = f"{where}: " if where else ""
    try:
        argv = shlex.split(command)
        raw = _RAW_WORD.findall(command)
        if len(raw) != len(argv):
            raise ValueError("unexpected quoting")
    except ValueError as exc:
        raise DocsTablesError(f"{prefix}cannot split `{command}` into words ({exc})") from None
    # A shell expands the globs of unquoted words only: so does this.
    unquoted = [not any(q in word for q in "'\"\\") for word in raw]
    allowed = (
        f"a generated block runs only `idsrl {' | '.join(IDSRL_COMMANDS)} ...` or "
        "`python scripts/<name>.py ...`"
    )
    if not argv:
        raise DocsTablesError(f"{prefix}empty command; {allowed}")
    if argv[0] == "idsrl":
        if len(argv) < 2 or argv[1] not in IDSRL_COMMANDS:
            sub = argv[1] if len(argv) > 1 else ""
            raise DocsTablesError(f"{prefix}refusing to run `idsrl {sub}`: {allowed}")
        head = argv[:2]
    elif argv[0] in ("python", "python3"):
        script = argv[1] if len(argv) > 1 else ""
        parts = Path(script).parts
        if not (len(parts) == 2 and parts[0] == "scripts" and script.endswith(".py")):
            raise DocsTablesError(f"{prefix}refusing to run `python {script}`: {allowed}")
        if not (root / script).is_file():
            raise DocsTablesError(f"{prefix}{script} does not exist (in {root})")
        head = argv[:2]
    else:
        raise DocsTablesError(f"{prefix}refusing to run {argv[0]!r}: {allowed}")
    args: list[str] = []
    for word, plain in zip(argv[2:], unquoted[2:], strict=True):
        if word.split("=", 1)[0] in WRITING_OPTIONS:
            raise DocsTablesError(
                f"{prefix}refusing {word.split('=', 1)[0]} in `{command}`: a generated block "
                "prints its table and writes no file"
            )
        if plain and not word.startswith("-") and _GLOB.search(word):
            matches = sorted(glob.glob(word, root_dir=root))
            if not matches:
                raise DocsTablesError(f"{prefix}{word!r} matches no path (in {root})")
            args += matches
        else:
            args.append(word)
    return head + args


@contextlib.contextmanager
def _in_directory(root: Path) -> Iterator[None]:
    previous = Path.cwd()
    os.chdir(root)
    try:
        yield
    finally:
        os.chdir(previous)


def run_command(argv: list[str], root: Path, where: str = "") -> str:
    """What ``argv`` (from :func:`parse_command`) prints, run in this process from ``root``;
    raises :class:`DocsTablesError` when it fails or prints nothing."""
    from idsrl import cli

    out, err = io.StringIO(), io.StringIO()
    saved_argv = sys.argv
    code: object = 0
    try:
        with _in_directory(root), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            if argv[0] == "idsrl":
                code = cli.main(argv[1:])
            else:
                sys.argv = [argv[1], *argv[2:]]
                runpy.run_path(argv[1], run_name="__main__")
    except SystemExit as exc:
        code = exc.code
        if isinstance(code, str):  # raise SystemExit("message")
            err.write(code + "\n")
            code = 1
    finally:
        sys.argv = saved_argv
    command = shlex.join(argv)
    prefix = f"{where}: " if where else ""
    if code not in (0, None):
        tail = " ".join((err.getvalue() or out.getvalue()).split())[-600:]
        raise DocsTablesError(f"{prefix}`{command}` failed (exit {code}): {tail}")
    text = out.getvalue()
    if not text.strip():
        raise DocsTablesError(f"{prefix}`{command}` printed nothing")
    if any(line.strip() == END or line.strip().startswith(BEGIN) for line in text.splitlines()):
        raise DocsTablesError(f"{prefix}`{command}` printed a generated-block marker")
    return text


def block_content(output: str) -> str:
    """A block's text from its command's output: a blank line, the output (trailing blank
    lines and spaces trimmed), a blank line."""
    lines = [line.rstrip() for line in output.strip("\n").splitlines()]
    return "\n" + "\n".join(lines) + "\n\n"


def regenerate(path: Path, text: str, root: Path) -> tuple[str, list[Block], list[Block]]:
    """``text`` with every block's content replaced by its command's output, its blocks, and
    those whose content changed."""
    blocks = find_blocks(path, text)
    pieces, stale, last = [], [], 0
    for block in blocks:
        where = f"{path}:{block.line}"
        content = block_content(run_command(parse_command(block.command, root, where), root,
                                            where))  # fmt: skip
        if content != text[block.start : block.end]:
            stale.append(block)
        pieces += [text[last : block.start], content]
        last = block.end
    pieces.append(text[last:])
    return "".join(pieces), blocks, stale


def default_files(root: Path) -> list[Path]:
    """``README.md`` and ``docs/results/*/*.md`` under ``root`` (relative paths, sorted)."""
    found: list[Path] = []
    for pattern in DEFAULT_FILES:
        found += [Path(p) for p in sorted(glob.glob(pattern, root_dir=root))]
    return found


def docs_tables(files: list[Path], check: bool = False, root: Path | None = None) -> int:
    """Regenerate (or with ``check`` only compare) the blocks of ``files`` (relative to
    ``root``, default the current directory); prints what it did or the diffs; returns the
    exit code: 0, or 1 when ``check`` found a stale block."""
    root = Path.cwd() if root is None else Path(root)
    paths = list(files) or default_files(root)
    if not paths:
        raise DocsTablesError(f"no Markdown files to read in {root} ({', '.join(DEFAULT_FILES)})")
    stale_total: list[Block] = []
    for path in paths:
        full = path if path.is_absolute() else root / path
        if not full.is_file():
            raise DocsTablesError(f"{path} does not exist")
        text = full.read_text(encoding="utf-8")
        new, blocks, stale = regenerate(path, text, root)
        count = len(blocks)
        if not count:
            if files:
                print(f"{path}: no generated blocks")
            continue
        if check:
            if stale:
                sys.stdout.writelines(
                    difflib.unified_diff(
                        text.splitlines(keepends=True),
                        new.splitlines(keepends=True),
                        f"{path} (as committed)",
                        f"{path} (as generated)",
                    )
                )
            stale_total += stale
            continue
        if new != text:
            atomic_write_bytes(full, new.encode("utf-8"))
        print(f"{path}: {count} generated block(s), {len(stale)} rewritten")
    if check and stale_total:
        for block in stale_total:
            print(f"stale: {block.path}:{block.line}: {block.command}", file=sys.stderr)
        print(
            f"idsrl docs-tables: {len(stale_total)} generated block(s) differ from what their "
            "commands print; run `idsrl docs-tables` and commit the result",
            file=sys.stderr,
        )
        return 1
    if check:
        print(f"idsrl docs-tables: every generated block of {len(paths)} file(s) is up to date")
    return 0


def run_docs_tables(args: DocsTablesArgs) -> int:
    """The ``idsrl docs-tables`` command."""
    return docs_tables(list(args.files), check=args.check)


def main(argv: list[str] | None = None) -> int:
    """``python -m idsrl.docs_tables [--check] [FILES...]``."""
    args = tyro.cli(DocsTablesArgs, args=argv, prog="python -m idsrl.docs_tables")
    try:
        return run_docs_tables(args)
    except ConfigError as exc:
        print(f"idsrl docs-tables: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
