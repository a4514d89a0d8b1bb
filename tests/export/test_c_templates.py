"""The C frame of an export is package data: every template file is found through importlib.resources
and substitutes with the keys casmm.export writes (and only those)."""

import tomllib
from importlib import resources
from pathlib import Path
from string import Template

import pytest

from casmm.export import c_templates

ROOT = Path(__file__).resolve().parents[2]

COMMON = {"casmm_version": "0", "generated_utc": "2000-01-01T00:00:00Z", "controller": "robust", "plant": "task",
          "contact": "scheduled"}
FLAGS = {"warn": "-Wall", "opt": "-O2"}
#: The keys casmm.export substitutes into each template, beside COMMON (casmm/export/codegen.py).
KEYS = {
    "EXPORT_H": ("nxc", "ng", "np", "nxp", "nx", "ny", "gain_names", "plant_state", "meas_state", "y_offsets", "dt",
                 "n_steps", "scenario", "substeps", "delay", "filter_tau"),
    "EXPORT_C": ("gains", "params", "scales", "wall", "x0"),
    "HARNESS_C": (),
    "MAKEFILE": tuple(FLAGS) + ("ctrl_rtol", "loop_rtol"),
    "CMAKELISTS": tuple(FLAGS),
    "README_MD": tuple(FLAGS),
}


def test_every_template_is_package_data():
    folder = resources.files("casmm.export").joinpath("templates")
    on_disk = sorted(p.name for p in folder.iterdir() if p.name.endswith(".in"))
    assert on_disk == sorted(c_templates.TEMPLATE_FILES.values())
    # the wheel ships what [tool.setuptools.package-data] names: every template matches its glob
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert data["casmm.export"] == ["templates/*.in"]


@pytest.mark.parametrize("name", sorted(KEYS))
def test_template_substitutes_with_the_exporter_keys(name):
    tmpl = getattr(c_templates, name)
    assert isinstance(tmpl, Template)
    keys = {**COMMON, **{k: f"<{k}>" for k in KEYS[name]}}
    tmpl.substitute(keys)  # KeyError if the template asks for a key the exporter does not give
    assert tmpl.is_valid() and set(tmpl.get_identifiers()) <= set(keys)
    assert "casmm_version" in tmpl.get_identifiers()  # every file says which casmm generated it

def test_read_template_keeps_the_bytes():
    for name, filename in c_templates.TEMPLATE_FILES.items():
        raw = resources.files("casmm.export").joinpath("templates", filename).read_bytes().decode()
        assert getattr(c_templates, name).template == raw
        assert "\r" not in raw  # no newline translation can change the generated C
