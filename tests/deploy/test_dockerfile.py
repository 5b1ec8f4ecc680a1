"""The container image's recipe (Dockerfile), checked without a Docker engine (none runs here):
it installs pounce exactly as deploy/setup does (editable, every version from constraints.txt),
its two variants name extras that exist, everything it copies is in the repository, and what
must not enter an image (the venv, runs, credentials) is ignored. BuildKit's own parser and
linter check its syntax: deploy/dockerfile_check (Go; see its main.go)."""

import re
import tomllib

from tests.league_db.conftest import ROOT


def instructions() -> list[tuple[str, str]]:
    text = re.sub(r"\\\n", " ", (ROOT / "Dockerfile").read_text())
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            word, _, rest = line.partition(" ")
            out.append((word.upper(), rest.strip()))
    return out


def test_the_image_installs_the_pinned_set_with_each_variant_s_extras():
    steps = instructions()
    installs = [rest for word, rest in steps if word == "RUN" and "pip install" in rest]
    assert installs and all("-c constraints.txt" in rest for rest in installs)
    assert any(re.search(r"pip install -c constraints.txt --no-build-isolation -e \"\.\[\$extras\]\"", r)
               for r in installs), installs
    variants = dict(re.findall(r"(\w+)\) extras=([\w,]+) ;;", " ".join(installs)))
    assert set(variants) == {"cpu", "cuda"}
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    for names in variants.values():
        assert all(name in extras for name in names.split(",")), names
    assert "cluster" in variants["cpu"] and "cuda" in variants["cuda"]
    # The cuda extra's own packages are pinned too (its CUDA wheels are in constraints.txt).
    pins = {line.split("==")[0].lower() for line in (ROOT / "constraints.txt").read_text().splitlines() if "==" in line}
    assert {"jax-cuda12-plugin", "jax-cuda12-pjrt", "nvidia-cudnn-cu12"} <= pins
    # The base image's Python is the one the pins are for.
    base = next(rest for word, rest in steps if word == "ARG" and rest.startswith("PYTHON_IMAGE="))
    assert re.match(r"PYTHON_IMAGE=python:3\.11\.\d+-slim", base), base


def test_everything_the_image_copies_exists_and_secrets_stay_out():
    for word, rest in instructions():
        if word == "COPY":
            *sources, _ = rest.split()
            for source in sources:
                assert (ROOT / source).exists(), source
    ignored = set((ROOT / ".dockerignore").read_text().split())
    assert {".git", ".venv", "runs", "deploy/certs", ".jax_cache"} <= ignored
