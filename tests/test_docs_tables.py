"""idsrl.docs_tables: the docs' tables regenerated from their marker comments, and --check."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import pytest

from idsrl.cli import main
from idsrl.docs_tables import (
    DocsTablesError,
    default_files,
    docs_tables,
    find_blocks,
    parse_command,
)


def write_run(root: Path, algo: str, seed: int, returns: list[float]) -> None:
    run = root / "runs" / "Hopper-v5" / algo / f"seed{seed}"
    run.mkdir(parents=True)
    with open(run / "metrics.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["step", "eval_return_mean"])
        for i, value in enumerate(returns):
            writer.writerow([5000 * (i + 1), value])
    config = {"algo": algo, "env": "Hopper-v5", "sparsity": None, "sparse_threshold": None,
              "seed": seed}  # fmt: skip
    (run / "config.json").write_text(json.dumps({"config": config}))


# Finals: ids 200, 220 (mean 210, sample std 14.1); sac 100, 110, 120 (110 ± 10).
TABLE = """| algo | dense Hopper-v5 |
|---|---:|
| ids | 210 ± 14 (200, 220) |
| sac | 110 ± 10 (100, 110, 120) |
"""


@pytest.fixture
def repo(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A repository root with five runs and a README whose one block is stale."""
    write_run(tmp_path, "ids", 0, [10, 200])
    write_run(tmp_path, "ids", 1, [30, 220])
    for seed, final in enumerate((100, 110, 120)):
        write_run(tmp_path, "sac", seed, [5, final])
    (tmp_path / "README.md").write_text(
        "# Results\n\nFinal returns:\n\n"
        "<!-- generated: idsrl table runs --layout final --digits 0\n"
        "    --no-notes -->\n"
        "| algo | typed by hand |\n"
        "<!-- end generated -->\n\nText after.\n"
    )
    monkeypatch.chdir(tmp_path)
    return tmp_path


def expected_readme() -> str:
    return (
        "# Results\n\nFinal returns:\n\n"
        "<!-- generated: idsrl table runs --layout final --digits 0\n"
        "    --no-notes -->\n\n" + TABLE + "\n<!-- end generated -->\n\nText after.\n"
    )


def test_block_is_regenerated_in_place(repo: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert docs_tables([Path("README.md")]) == 0
    assert (repo / "README.md").read_text() == expected_readme()
    assert "README.md: 1 generated block(s), 1 rewritten" in capsys.readouterr().out
    assert sorted(p.name for p in repo.iterdir()) == ["README.md", "runs"]  # no temporary left
    # Regenerating again changes nothing: the output is deterministic.
    assert docs_tables([Path("README.md")]) == 0
    assert (repo / "README.md").read_text() == expected_readme()
    assert "1 generated block(s), 0 rewritten" in capsys.readouterr().out


def test_check_fails_on_a_hand_edited_number_and_passes_after_regeneration(
    repo: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    docs_tables([Path("README.md")])
    capsys.readouterr()
    readme = repo / "README.md"
    readme.write_text(readme.read_text().replace("110 ± 10", "112 ± 10"))
    edited = readme.read_text()
    assert docs_tables([Path("README.md")], check=True) == 1
    captured = capsys.readouterr()
    assert "-| sac | 112 ± 10 (100, 110, 120) |" in captured.out  # a unified diff
    assert "+| sac | 110 ± 10 (100, 110, 120) |" in captured.out
    assert "--- README.md (as committed)" in captured.out
    assert "stale: README.md:5: idsrl table runs --layout final --digits 0 --no-notes" in (
        captured.err
    )
    assert readme.read_text() == edited  # --check writes nothing
    # The CLI exits 1 on it, and 0 once the block is regenerated.
    assert main(["docs-tables", "--check", "README.md"]) == 1
    assert main(["docs-tables", "README.md"]) == 0
    assert main(["docs-tables", "--check", "README.md"]) == 0
    assert readme.read_text() == expected_readme()
    assert "is up to date" in capsys.readouterr().out


def test_a_new_run_makes_the_block_stale(repo: Path) -> None:
    docs_tables([Path("README.md")])
    write_run(repo, "ids", 2, [20, 240])
    assert docs_tables([Path("README.md")], check=True) == 1


@pytest.mark.parametrize(
    ("command", "message"),
    [
        ("rm -rf runs", "refusing to run 'rm'"),
        ("bash scripts/test.sh", "refusing to run 'bash'"),
        ("idsrl train --steps 10", "refusing to run `idsrl train`"),
        ("idsrl docs-tables", "refusing to run `idsrl docs-tables`"),
        ("python -c 'print(1)'", "refusing to run `python -c`"),
        ("python scripts/../evil.py", "refusing to run `python scripts/../evil.py`"),
        ("python /tmp/x.py", "refusing to run `python /tmp/x.py`"),
        ("python scripts/missing.py", "scripts/missing.py does not exist"),
        ("idsrl table runs --out t.md", "refusing --out"),
        ("idsrl table runs --out=t.md", "refusing --out"),
        ("idsrl table nowhere*", "'nowhere*' matches no path"),
        ("idsrl table 'unclosed", "cannot split"),
    ],
)
def test_anything_but_the_projects_table_commands_is_refused(
    repo: Path, command: str, message: str
) -> None:
    with pytest.raises(DocsTablesError, match=re.escape(message)) as info:
        parse_command(command, repo, "README.md:5")
    assert str(info.value).startswith("README.md:5: ")
    assert "\n" not in str(info.value)  # one line


def test_a_refused_command_is_a_one_line_error_and_nothing_runs(
    repo: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (repo / "doc.md").write_text("<!-- generated: rm -rf runs -->\n<!-- end generated -->\n")
    assert main(["docs-tables", "doc.md"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("idsrl: error: doc.md:1: refusing to run 'rm'")
    assert err.count("\n") == 1
    assert (repo / "runs").is_dir()


def test_scripts_run_with_their_globs_expanded_in_order(
    repo: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (repo / "scripts").mkdir()
    (repo / "scripts" / "echo_args.py").write_text(
        "import sys\nprint('| arg |')\nprint('|---|')\n"
        "for a in sys.argv[1:]:\n    print(f'| {a} |')\n"
    )
    (repo / "doc.md").write_text(
        "<!-- generated: python scripts/echo_args.py runs/Hopper-v5/sac/seed* 'two words'\n"
        "    '[not a glob]*' -->\n<!-- end generated -->\n"
    )
    assert docs_tables([Path("doc.md")]) == 0
    assert (repo / "doc.md").read_text() == (
        "<!-- generated: python scripts/echo_args.py runs/Hopper-v5/sac/seed* 'two words'\n"
        "    '[not a glob]*' -->\n\n"
        "| arg |\n|---|\n| runs/Hopper-v5/sac/seed0 |\n| runs/Hopper-v5/sac/seed1 |\n"
        "| runs/Hopper-v5/sac/seed2 |\n| two words |\n| [not a glob]* |\n\n"
        "<!-- end generated -->\n"
    )


def test_a_failing_command_names_the_block(repo: Path) -> None:
    (repo / "scripts").mkdir()
    (repo / "scripts" / "fail.py").write_text("raise SystemExit('no rows here')\n")
    (repo / "doc.md").write_text(
        "\n\n<!-- generated: idsrl table runs --metric nope -->\n<!-- end generated -->\n"
        "<!-- generated: python scripts/fail.py -->\n<!-- end generated -->\n"
    )
    with pytest.raises(DocsTablesError, match=r"doc.md:3: `idsrl table runs --metric nope` "
                       r"failed \(exit 2\): .*has no column 'nope'"):  # fmt: skip
        docs_tables([Path("doc.md")])
    (repo / "doc.md").write_text(
        "<!-- generated: python scripts/fail.py -->\n<!-- end generated -->\n"
    )
    with pytest.raises(DocsTablesError, match=r"doc.md:1: .* failed \(exit 1\): no rows here"):
        docs_tables([Path("doc.md")])


def test_malformed_markers_are_clear_errors(tmp_path: Path) -> None:
    doc = Path("doc.md")
    with pytest.raises(DocsTablesError, match=r"doc.md:3: the block of `idsrl table runs` has no "
                       r"'<!-- end generated -->' line after it"):  # fmt: skip
        find_blocks(doc, "text\n\n<!-- generated: idsrl table runs -->\n| a |\n")
    with pytest.raises(DocsTablesError, match=r"doc.md:2: '<!-- end generated -->' without"):
        find_blocks(doc, "text\n<!-- end generated -->\n")
    with pytest.raises(DocsTablesError, match=r"doc.md:2: a new .* opened at line 1"):
        find_blocks(doc, "<!-- generated: idsrl table a -->\n<!-- generated: idsrl table b -->\n")
    with pytest.raises(DocsTablesError, match=r"doc.md:1: .* is never closed by '-->'"):
        find_blocks(doc, "<!-- generated: idsrl table a\n| a |\n")
    with pytest.raises(DocsTablesError, match=r"doc.md:1: .* names no command"):
        find_blocks(doc, "<!-- generated: -->\n<!-- end generated -->\n")
    # A marker quoted inside a line (as here, in prose) is not a marker.
    prose = "Write `<!-- generated: CMD -->` then `<!-- end generated -->`.\n"
    assert find_blocks(doc, prose) == []
    (block,) = find_blocks(doc, "a\n<!-- generated: idsrl  table\n   runs -->\nold\n"
                           "<!-- end generated -->\n")  # fmt: skip
    assert (block.line, block.command) == (2, "idsrl table runs")


def test_default_files_are_the_readme_and_the_results_docs(tmp_path: Path) -> None:
    (tmp_path / "docs" / "results" / "study").mkdir(parents=True)
    (tmp_path / "docs" / "results" / "study" / "README.md").write_text("")
    (tmp_path / "docs" / "results" / "study" / "table.md").write_text("")
    (tmp_path / "docs" / "other.md").write_text("")
    (tmp_path / "README.md").write_text("")
    assert default_files(tmp_path) == [
        Path("README.md"),
        Path("docs/results/study/README.md"),
        Path("docs/results/study/table.md"),
    ]
