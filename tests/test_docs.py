"""The README, the docs pages and results_cpu/CONCLUSIONS.md keep the shape they promise."""

import glob
import os
import re

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NARRATION = re.compile(r"\bsessions? [0-9]+|\bthis session\b|\bnext session\b", re.I)


def _read(path):
    with open(os.path.join(ROOT, path)) as handle:
        return handle.read()


def test_readme_fits_on_a_screen_and_names_the_two_commands():
    text = _read("README.md")
    assert len(text.splitlines()) <= 200
    assert "make demo" in text and "make test" in text


def test_readme_links_to_docs_pages_that_exist():
    for target in re.findall(r"\]\((docs/[^)#]+)\)", _read("README.md")):
        assert os.path.exists(os.path.join(ROOT, target)), target


def test_conclusions_is_a_numbered_table_with_short_statuses():
    rows = [line for line in _read("results_cpu/CONCLUSIONS.md").splitlines()
            if re.match(r"^\| \d+ \|", line)]
    assert [int(row.split("|")[1]) for row in rows] == list(range(1, len(rows) + 1))
    for row in rows:
        status = row.split("|")[3]
        assert len(status.split()) <= 25, row[:80]


def test_no_text_narrates_how_the_project_was_built():
    paths = ["README.md", *glob.glob("docs/**/*.md", root_dir=ROOT, recursive=True),
             *glob.glob("results_cpu/**/*.md", root_dir=ROOT, recursive=True)]
    for path in paths:
        assert not NARRATION.search(_read(path)), path
