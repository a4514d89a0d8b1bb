"""Packaging: one version, a LICENSE, mujoco in an ``engine`` extra that ``test`` includes.

The version is written once, in ``casmm/__init__.py``; ``pyproject.toml`` declares it dynamic and
setuptools reads it statically (``[tool.setuptools.dynamic] version = {attr = ...}``, no import), so
an editable install, a wheel and an sdist carry the number ``casmm.__version__`` says. The sdist is
built here from a copy of the sources with setuptools' own backend (offline, ~1 s); a wheel build
would need the ``wheel`` package, which the venv does not have.
"""

import importlib.metadata
import re
import shutil
import subprocess
import sys
import tarfile
import tomllib
import warnings
from pathlib import Path

import pytest

import casmm

ROOT = Path(__file__).resolve().parents[2]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_version_is_written_once():
    project = PYPROJECT["project"]
    assert "version" not in project and "version" in project["dynamic"]
    assert PYPROJECT["tool"]["setuptools"]["dynamic"]["version"] == {"attr": "casmm.__version__"}
    assert re.fullmatch(r"\d+\.\d+\.\d+", casmm.__version__)
    lines = [ln for ln in (ROOT / "casmm" / "__init__.py").read_text().splitlines() if "__version__ =" in ln]
    assert len(lines) == 1 and f'"{casmm.__version__}"' in lines[0]


def test_setuptools_reads_the_same_version():
    from setuptools.config.pyprojecttoml import read_configuration

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # setuptools 65 calls [tool.setuptools] in pyproject.toml "beta"
        conf = read_configuration(ROOT / "pyproject.toml", expand=True, ignore_option_errors=False)
    assert conf["project"]["version"] == casmm.__version__


def test_installed_metadata_agrees():
    try:
        installed = importlib.metadata.version("casmm")
    except importlib.metadata.PackageNotFoundError:
        pytest.skip("casmm is imported from the source tree, not installed")
    assert installed == casmm.__version__  # editable (make test) or not: the same attribute


def test_sdist_carries_version_license_and_templates(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(ROOT / name, src / name)
    shutil.copytree(ROOT / "casmm", src / "casmm", ignore=shutil.ignore_patterns("__pycache__"))
    out = tmp_path / "dist"
    proc = subprocess.run([sys.executable, "-c", f"from setuptools import build_meta; "
                           f"print(build_meta.build_sdist({str(out)!r}))"], cwd=src, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    name = proc.stdout.split()[-1]
    assert name == f"casmm-{casmm.__version__}.tar.gz"
    with tarfile.open(out / name) as tar:
        names = tar.getnames()
        top = f"casmm-{casmm.__version__}"
        pkg_info = tar.extractfile(f"{top}/PKG-INFO").read().decode()
    assert f"\nVersion: {casmm.__version__}\n" in pkg_info and "\nLicense-File: LICENSE\n" in pkg_info
    assert "\nProvides-Extra: engine\n" in pkg_info
    assert f"{top}/LICENSE" in names
    assert {f"{top}/casmm/export/templates/{t}" for t in ("casmm_export.c.in", "casmm_export.h.in", "harness.c.in")} \
        <= set(names)


def test_license_is_mit():
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License\n") and "Copyright (c) 2026 casmm maintainers" in text
    assert PYPROJECT["project"]["license"] == {"text": "MIT"}


def test_mujoco_is_an_extra_that_test_includes():
    deps = PYPROJECT["project"]["dependencies"]
    extras = PYPROJECT["project"]["optional-dependencies"]
    assert not [d for d in deps if d.startswith("mujoco")]  # the core works without the engine
    assert extras["engine"] == ["mujoco>=3.1"]
    self_extras = {e.strip() for d in extras["test"] if d.startswith("casmm[") for e in d[6:-1].split(",")}
    # the test extra pulls the engine, the sweep store + Dask and arb (the proved bounds)
    assert {"engine", "dask", "rigorous"} <= self_extras and any(d.startswith("hypothesis") for d in extras["test"])
    assert "casmm[sweep]" in extras["dask"] and any(d.startswith("pyarrow") for d in extras["sweep"])
    assert any(d.startswith("python-flint") for d in extras["rigorous"])
    assert not [d for d in deps if d.startswith(("dask", "distributed", "pyarrow", "python-flint"))]
    # make test / make reproduce install the test extra, hence the engine
    makefile = (ROOT / "Makefile").read_text()
    assert "-e '.[test]'" in makefile
    # make test's workers need the plugin from the test extra
    assert "-n $(TEST_WORKERS)" in makefile and any(d.startswith("pytest-xdist") for d in extras["test"])
