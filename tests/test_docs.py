"""The code on the docs pages runs as written."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
PAGES = ["api.md", "modules.md", "../README.md"]


def python_blocks(page: str) -> str:
    text = (DOCS / page).read_text()
    return "\n".join(re.findall(r"```python\n(.*?)```", text, flags=re.S))


@pytest.mark.parametrize("page", PAGES)
def test_docs_page_runs(page):
    code = python_blocks(page)
    assert code.strip(), f"{page} has no python blocks"
    exec(compile(code, str(DOCS / page), "exec"), {"__name__": "__docs__"})


def test_nothing_cites_files_a_user_does_not_have():
    """The works are cited by name, the Centipede's facts are in docs/robots.md: no file of the
    repository points at the project's private reference folder or calls a paper "the seed"."""
    files = [p for pattern in ("gnnpolicy/**/*.py", "recipes/*.py", "benchmarks/*.py", "tests/*.py", "docs/*.md", "*.md")
             for p in ROOT.glob(pattern)]
    this = Path(__file__).resolve()
    words = ("shared/" + "reference", "first " + "seed", "second " + "seed", "the " + "seed's")
    hits = [f"{p.relative_to(ROOT)}: {w}" for p in files if p.resolve() != this for w in words if w in p.read_text()]
    assert not hits, hits


def test_scripts_set_the_process_defaults_before_torch_and_mujoco():
    """OpenMP and MuJoCo read the thread and GL settings when torch and mujoco first load, and
    ``import gnnpolicy`` sets none: every recipe, benchmark and the tests' conftest calls
    ``set_process_defaults()`` before any import that loads them."""
    loaders = ("torch", "torchrl", "tensordict", "mujoco", "stable_baselines3", "torch_geometric", "update_rate",
               "gymnasium", "numpy")
    late = []
    for path in [*ROOT.glob("recipes/*.py"), *ROOT.glob("benchmarks/*.py"), ROOT / "tests" / "conftest.py"]:
        text = path.read_text()
        if not re.search(r"^set_process_defaults\(\)", text, flags=re.M):
            late.append(f"{path.relative_to(ROOT)}: no set_process_defaults() call")
            continue
        before = text[:re.search(r"^set_process_defaults\(\)", text, flags=re.M).start()]
        imports = re.findall(r"^(?:import|from) ([\w.]+)", before, flags=re.M)
        early = [name for name in imports if name.split(".")[0] in loaders or (name.startswith("gnnpolicy")
                                                                               and name != "gnnpolicy.process")]
        if early:
            late.append(f"{path.relative_to(ROOT)}: {early} before set_process_defaults()")
    assert not late, late
