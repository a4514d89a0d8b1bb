"""The C frame of an export is package data: every template file is found through importlib.resources
and substitutes with the keys casmm.export writes (and only those)."""

import re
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
                 "n_steps", "scenario", "substeps", "delay", "filter_tau", "torque_limits", "loop_n_out"),
    "EXPORT_C": ("gains", "params", "scales", "wall", "x0", "tau_lim"),
    "HARNESS_C": (),
    "MAKEFILE": tuple(FLAGS) + ("ctrl_rtol", "loop_rtol"),
    "CMAKELISTS": tuple(FLAGS),
    "README_MD": tuple(FLAGS) + ("force_measurement", "limits_readme", "design"),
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


def _status_enum() -> dict:
    """name -> value of the casmm_status enum in the header template."""
    body = re.search(r"typedef enum casmm_status \{(.*?)\} casmm_status;", c_templates.EXPORT_H.template, re.S)
    assert body, "casmm_export.h.in defines no casmm_status enum"
    return {m.group(1): int(m.group(2)) for m in re.finditer(r"(CASMM_\w+) = (-?\d+)", body.group(1))}


def test_status_codes_are_distinct_and_documented():
    """Every status of the header is in docs/export.md's table with its value, and nothing else is."""
    codes = _status_enum()
    assert codes["CASMM_OK"] == 0 and len(set(codes.values())) == len(codes) >= 7
    assert all(v < 0 for k, v in codes.items() if k != "CASMM_OK")  # > 0 is left to the generated code
    docs = (ROOT / "docs" / "export.md").read_text()
    section = docs[docs.index("## Status codes"):docs.index("## Memory, reentrancy")]
    table = {m.group(1): int(m.group(2)) for m in re.finditer(r"^\| `(CASMM_\w+)` \| (-?\d+) \|", section, re.M)}
    assert table == codes
    c_src = c_templates.EXPORT_C.template
    for name in codes:  # each has a name for messages
        assert f'case {name}: return "{name}";' in c_src, name
