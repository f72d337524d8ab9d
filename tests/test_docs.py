"""The documentation lives in the repository: every relative link in README.md and docs/
leads to a file that exists, the README stays short and opens with its two commands, and
no page names files outside the repository."""

from __future__ import annotations

import re
from pathlib import Path

from e2e import ROOT

PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"\]\(([^)\s]+)\)")


def relative_links(page: Path) -> list[str]:
    return [
        t
        for t in LINK.findall(page.read_text())
        if not re.match(r"[a-z]+:", t) and not t.startswith("#")
    ]


def test_every_relative_link_leads_to_a_file():
    dangling = []
    for page in PAGES:
        for target in relative_links(page):
            path = (page.parent / target.split("#", 1)[0]).resolve()
            if not path.exists() or ROOT not in path.parents:
                dangling.append(f"{page.relative_to(ROOT)} -> {target}")
    assert dangling == []
    assert sum(len(relative_links(p)) for p in PAGES) > 20  # the check checks something


def test_the_readme_is_short_and_opens_with_the_two_commands():
    text = (ROOT / "README.md").read_text()
    assert len(text.encode()) <= 10 * 1024
    blocks = re.findall(r"```bash\n(.*?)\n```", text, flags=re.S)
    assert "python launch.py" in blocks[0] and "pytest" in blocks[1]
    assert blocks[1] in (ROOT / ".ci" / "run").read_text()  # CI runs exactly the README's tests


def test_no_page_points_outside_the_repository():
    for page in PAGES:
        text = page.read_text()
        assert "../shared" not in text and "design.md" not in text, page
        assert not re.search(r"\b[Ii]ssue \d+", text), page


def test_the_settings_table_is_the_declarations():
    """docs/cli.md's table of settings is ``python -m common.config``, current."""
    from common.config import markdown_table

    text = (ROOT / "docs" / "cli.md").read_text()
    table = text.split("<!-- settings: python -m common.config -->\n", 1)[1]
    assert table.split("\n<!-- end settings -->", 1)[0] == markdown_table()


def test_the_readme_draws_the_layout_as_it_is():
    """The README's layout block has one line per package, and every package is in it."""
    text = (ROOT / "README.md").read_text()
    block = text.split("## Layout", 1)[1].split("```", 2)[1]
    drawn = {line.split()[0].rstrip("/") for line in block.strip().splitlines()}
    packages = {p.parent.relative_to(ROOT).as_posix() for p in ROOT.glob("*/__init__.py")}
    packages |= {p.parent.relative_to(ROOT).as_posix() for p in ROOT.glob("common/*/__init__.py")}
    packages -= {"tests"}
    assert packages <= drawn, packages - drawn
    for name in drawn:
        assert (ROOT / name).exists(), name


#: the flags whose value a command in the docs names as a file of the checkout
FILE_FLAGS = re.compile(
    r"--(?:plant-params|config|sensors|reference|disturbance)[ =]([\w./-]+\.(?:toml|csv))"
)


def test_every_file_a_command_in_the_docs_names_is_in_the_checkout():
    """A command written in README.md or docs/ runs as written from the checkout's root:
    each file it gives to --plant-params, --config, --sensors, --reference or --disturbance
    exists (placeholders in capitals, FILE.toml, are not files)."""
    missing = []
    for page in PAGES:
        text = page.read_text()
        fenced = re.findall(r"```\w*\n(.*?)```", text, flags=re.S)
        inline = re.findall(r"`([^`\n]+)`", re.sub(r"```\w*\n.*?```", "", text, flags=re.S))
        for span in [*fenced, *inline]:
            for path in FILE_FLAGS.findall(span):
                if not path.split("/")[-1].split(".")[0].isupper() and not (ROOT / path).exists():
                    missing.append(f"{page.relative_to(ROOT)}: {path} in `{span}`")
    assert not missing, missing
