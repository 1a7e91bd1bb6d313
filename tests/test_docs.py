"""The code on the docs pages runs as written."""

import ast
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


# ------------------------------------------------------------------ the commands the docs show
DOC_PAGES = sorted([ROOT / "README.md", *DOCS.glob("*.md")])
SCRIPT = re.compile(r"(?:^|\s)python\s+((?:recipes|benchmarks|results)/[\w/]+\.py)((?:\s.*)?)$")


def shown_commands() -> list[tuple[str, str, list[str]]]:
    """Every ``python <script> ...`` line of the pages' shell blocks: (page, script, arguments)."""
    import shlex

    found = []
    for page in DOC_PAGES:
        for block in re.findall(r"```(?:bash|sh|shell|console)\n(.*?)```", page.read_text(), flags=re.S):
            for line in block.replace("\\\n", " ").splitlines():
                match = SCRIPT.search(line)
                if match:
                    found.append((page.name, match.group(1), shlex.split(match.group(2), comments=True)))
    return found


def test_the_docs_show_commands():
    assert len(shown_commands()) >= 20


@pytest.mark.parametrize("page, script, args", shown_commands(), ids=lambda v: v if isinstance(v, str) else None)
def test_every_command_in_the_docs_names_a_script_and_keys_that_exist(page, script, args):
    """Parsed, not run: the script exists; a recipe's ``key=value`` overrides are keys of its
    config with values of their types; a benchmark's ``--flags`` are its own."""
    from gnnpolicy.training import import_recipe, parse_overrides

    path = ROOT / script
    assert path.is_file(), f"{page} shows {script}, which does not exist"
    flags = [a.split("=")[0] for a in args if a.startswith("--")]
    if script.startswith("recipes/"):
        assert set(flags) <= {"--help", "-h", "--check"}, f"{page}: {script} takes no {flags}"
        overrides = [a for a in args if not a.startswith("-")]
        parse_overrides(import_recipe(path).Config, overrides)
    else:
        source = path.read_text()
        unknown = [flag for flag in flags if f'"{flag}"' not in source]
        assert not unknown, f"{page}: {script} has no {unknown}"


def test_no_doc_names_a_path_outside_the_repository():
    outside = re.compile(r"(?<![\w.~-])/(?:work|home|tmp|root|Users|mnt|data|scratch|opt)/")
    hits = [f"{page.relative_to(ROOT)}:{n}" for page in DOC_PAGES
            for n, line in enumerate(page.read_text().splitlines(), 1) if outside.search(line)]
    assert not hits, hits


def test_every_file_a_doc_links_to_exists():
    missing = []
    for page in DOC_PAGES:
        for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text()):
            if target.startswith(("http://", "https://", "#", "mailto:")):
                continue
            if not (page.parent / target.split("#")[0]).exists():
                missing.append(f"{page.relative_to(ROOT)} -> {target}")
    assert not missing, missing


def test_each_recipe_says_where_its_results_are_on_the_results_page():
    """Every recipe's and study's ``--help`` header (its docstring up to the examples) names a
    section of docs/results.md that exists."""
    headings = {line.lstrip("#").strip() for line in (DOCS / "results.md").read_text().splitlines()
                if line.startswith("#")}
    for script in sorted((ROOT / "recipes").glob("*.py")):
        header = ast.get_docstring(ast.parse(script.read_text())).split("\n\n    python")[0]
        cited = re.findall(r'docs/results\.md, "([^"]+)"', " ".join(header.split()))
        assert cited, f"{script.name}'s --help header does not say where its results are"
        assert all(name in headings for name in cited), (script.name, cited)
