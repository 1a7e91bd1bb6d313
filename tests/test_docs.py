"""The code on the docs pages runs as written."""

import re
from pathlib import Path

import pytest

DOCS = Path(__file__).resolve().parents[1] / "docs"
PAGES = ["api.md", "modules.md"]


def python_blocks(page: str) -> str:
    text = (DOCS / page).read_text()
    return "\n".join(re.findall(r"```python\n(.*?)```", text, flags=re.S))


@pytest.mark.parametrize("page", PAGES)
def test_docs_page_runs(page):
    code = python_blocks(page)
    assert code.strip(), f"{page} has no python blocks"
    exec(compile(code, str(DOCS / page), "exec"), {"__name__": "__docs__"})
