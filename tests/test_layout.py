"""The package's folders are its data flow: each layer imports only the layers below it."""

import ast
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "gnnpolicy"

#: Each room's layer; a module may import its own layer and those below.
LAYERS = {
    "compat": 0, "process": 0, "robots": 0,
    "graph": 1,
    "envs": 2, "transforms": 2, "nn": 2,
    "factories": 3,
    "modules": 4,
    "losses": 5,
    "training": 6,
}


def room(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def imported_modules(path: Path) -> set[str]:
    """Every ``gnnpolicy.*`` module ``path`` imports, at its top or inside a function; a name taken
    from the package itself (``from gnnpolicy import make_env``) counts as the module it loads."""
    import gnnpolicy

    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names if alias.name.startswith("gnnpolicy.")}
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path}: relative import (gnnpolicy imports by absolute name)"
            if node.module and node.module.startswith("gnnpolicy."):
                found.add(node.module)
            elif node.module == "gnnpolicy":
                found |= {gnnpolicy._EXPORTS.get(alias.name, f"gnnpolicy.{alias.name}") for alias in node.names}
    return found


def test_every_room_has_a_layer():
    rooms = {p.stem if p.is_file() else p.name for p in PACKAGE.iterdir() if not p.name.startswith("__")
             and (p.suffix == ".py" or (p / "__init__.py").exists())}
    assert rooms == set(LAYERS), rooms ^ set(LAYERS)


def test_no_module_imports_a_layer_above_its_own():
    upward = []
    for path in PACKAGE.rglob("*.py"):
        own = path.relative_to(ROOT).with_suffix("").as_posix().replace("/", ".")
        if own == "gnnpolicy.__init__":
            continue
        for module in imported_modules(path):
            if LAYERS[room(module)] > LAYERS[room(own)]:
                upward.append(f"{own} imports {module}")
    assert not upward, upward


def test_no_two_files_share_a_name_and_no_grab_bag_or_output_like_folder():
    names = Counter(p.name for p in PACKAGE.rglob("*.py") if p.name != "__init__.py")
    assert not [name for name, count in names.items() if count > 1]
    assert not (PACKAGE / "utils").exists() and not (PACKAGE / "runs").exists()


def test_no_recipe_imports_another():
    """A recipe runs another as a child process (``gnnpolicy.training.launch``), never as a module:
    each stays a script that reads as its algorithm with its own config."""
    recipes = sorted((ROOT / "recipes").glob("*.py"))
    names = {path.stem for path in recipes}
    found = []
    for path in recipes:
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Name) and node.id in ("import_recipe", "run_path", "import_module"):
                found.append(f"{path.name} calls {node.id}")
            elif isinstance(node, ast.Attribute) and node.attr in ("import_recipe", "run_path", "import_module"):
                found.append(f"{path.name} calls {node.attr}")
            elif isinstance(node, ast.ImportFrom) and node.names and any(
                    alias.name == "import_recipe" for alias in node.names):
                found.append(f"{path.name} imports import_recipe")
            elif isinstance(node, (ast.Import, ast.ImportFrom)):
                modules = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
                found += [f"{path.name} imports {m}" for m in modules if m.split(".")[0] in names]
    assert recipes and not found, found
