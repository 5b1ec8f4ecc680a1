"""The design's import rules, read from the code: no service imports another, sim/ imports no
service, and nothing but the `pounce` command line imports services/dashboard/."""

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[2]
SERVICES = ("learner", "actor_pool", "evaluator", "league_db", "dashboard")


def imports(path: pathlib.Path) -> list[tuple[int, str]]:
    """(line, module) of every absolute import in a file, lazy ones inside functions included."""
    out = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module))
            if node.module == "services":  # from services import learner
                out += [(node.lineno, f"services.{a.name}") for a in node.names]
    return out


def broken_rules() -> list[str]:
    broken = []
    for path in sorted(p for folder in ("services", "sim", "deploy", "benchmarks")
                       for p in (ROOT / folder).rglob("*.py")):
        rel = path.relative_to(ROOT)
        parts = rel.parts
        own = parts[1] if parts[0] == "services" and len(parts) > 2 else None
        for line, module in imports(path):
            names = module.split(".")
            target = names[1] if names[0] == "services" and len(names) > 1 else None
            if parts[0] == "sim" and names[0] == "services":
                broken.append(f"{rel}:{line} sim/ imports {module}")
            elif own in SERVICES and target in SERVICES and target != own:
                broken.append(f"{rel}:{line} service {own} imports {module}")
            elif target == "dashboard" and own != "dashboard" and str(rel) != "services/cli.py":
                broken.append(f"{rel}:{line} imports {module} (only services/cli.py may)")
    return broken


def test_the_import_rules_hold():
    assert broken_rules() == []


def test_the_check_sees_a_broken_rule(tmp_path, monkeypatch):
    bad = ROOT / "services" / "league_db" / "_import_rule_probe.py"
    bad.write_text("def f():\n    from services.evaluator import ratings\n")
    try:
        assert broken_rules() == ["services/league_db/_import_rule_probe.py:2 service league_db imports "
                                  "services.evaluator"]
    finally:
        bad.unlink()


def test_the_supervisor_and_its_profile_reader_load_neither_jax_nor_zenoh():
    """It starts (fork + exec) every service, so nothing of JAX or Zenoh may be loaded in it."""
    import subprocess
    import sys

    probe = "import sys, deploy.supervisor, deploy.profile; print(sorted({'jax', 'zenoh'} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "[]", out.stderr[-2000:] or out.stdout
