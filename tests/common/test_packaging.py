"""Every third-party module the code imports directly is a declared dependency of the package
(pyproject.toml), not something that happens to arrive with another one."""

import ast
import importlib.metadata
import pathlib
import re
import sys
import tomllib

ROOT = pathlib.Path(__file__).resolve().parents[2]
LOCAL = {"services", "sim", "deploy", "benchmarks", "tests"}


def declared() -> set[str]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    specs = list(project["dependencies"])
    for extra in project.get("optional-dependencies", {}).values():
        specs += extra
    return {re.split(r"[\[=<>!~ ;]", s, maxsplit=1)[0].lower().replace("_", "-") for s in specs}


def imported_roots() -> dict[str, str]:
    """Top-level module -> the first file importing it, over services/, sim/ and deploy/."""
    roots: dict[str, str] = {}
    for folder in ("services", "sim", "deploy"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                names = []
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                for name in names:
                    root = name.split(".")[0]
                    if root not in sys.stdlib_module_names and root not in LOCAL:
                        roots.setdefault(root, str(path.relative_to(ROOT)))
    return roots


def test_every_directly_imported_module_is_declared():
    wanted = declared()
    providers = importlib.metadata.packages_distributions()
    missing = []
    for module, where in sorted(imported_roots().items()):
        dists = {d.lower().replace("_", "-") for d in providers.get(module, [])}
        assert dists, f"{where} imports {module}, which no installed distribution provides"
        if not dists & wanted:
            missing.append(f"{module} (from {sorted(dists)}, imported in {where})")
    assert not missing, "imported but not declared in pyproject.toml: " + "; ".join(missing)


def test_the_check_sees_a_missing_declaration():
    # msgpack is imported by the codec; without its line the check above would name it.
    roots = imported_roots()
    assert "msgpack" in roots and "msgpack" in declared()
    providers = importlib.metadata.packages_distributions()
    assert not {d.lower() for d in providers["msgpack"]} & (declared() - {"msgpack"})
