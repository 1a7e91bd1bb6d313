"""The results page is made from the data in the repository: its tables are what results/build.py
makes of results/data/ and results/benchmarks/, the data are compact, and they name no machine path."""

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_the_pages_tables_are_those_of_the_data():
    done = subprocess.run([sys.executable, str(ROOT / "results" / "build.py"), "--check"], capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr


def test_the_run_data_are_compact_and_name_no_path_of_a_machine():
    files = [p for p in (ROOT / "results").rglob("*") if p.is_file()]
    assert sum(p.stat().st_size for p in files) < 1_000_000
    outside = re.compile(r"(?<![\w.~-])/(?:work|home|tmp|root|Users|mnt|scratch)/")
    assert not [p.name for p in files if outside.search(p.read_text(errors="replace"))]


def test_every_figure_the_pages_show_is_made_by_the_build():
    source = (ROOT / "results" / "build.py").read_text()
    for page in (ROOT / "README.md", ROOT / "docs" / "results.md"):
        for figure in re.findall(r"figures/(\w+\.png)", page.read_text()):
            assert f'"{figure}"' in source, f"{page.name} shows {figure}, which results/build.py does not make"
