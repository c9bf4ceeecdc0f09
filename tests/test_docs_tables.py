"""The README's result tables are what the committed code prints (bench/docs_tables.py, ``make docs-tables``)."""

import pytest

from bench.docs_tables import BLOCKS, FILES, ROOT, comparable, read_block, run_block


def test_every_result_table_of_the_readmes_is_a_regenerated_block():
    """Every comparison table (a header starting '| method') sits inside a <!-- table:NAME --> block of BLOCKS."""
    for rel in FILES:
        lines = (ROOT / rel).read_text().splitlines()
        inside = None
        for ln in lines:
            if ln.startswith("<!-- table:"):
                inside = ln[len("<!-- table:"):-len(" -->")]
                assert inside in BLOCKS, (rel, inside)
            elif ln == "<!-- /table -->":
                inside = None
            elif ln.startswith("| method"):
                assert inside is not None, f"{rel}: a result table outside a regenerated block: {ln[:60]}"


@pytest.mark.parametrize("name", [n for n, b in BLOCKS.items() if b.cheap])
def test_cheap_blocks_match_a_fresh_run(name, tmp_path):
    """A fresh run of the block's command prints, cell for cell (wall times aside), the README's table."""
    fresh = comparable(run_block(name, tmp_path))
    for rel in FILES:
        old = read_block((ROOT / rel).read_text(), name)
        if old is not None:
            assert comparable(old) == fresh, f"{rel} block {name} is stale: run make docs-tables TABLES={name}"
