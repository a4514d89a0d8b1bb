"""Every public name of casmm has a docstring (issue 29: the API reference is generated from them).

What counts as public, and as documented:

* A module or package: it must have a module docstring.
* A module's public names are its ``__all__``; a module without ``__all__`` (the command modules,
  :mod:`casmm.report.readme_text`) exports the functions and classes it defines, and the names it
  assigns at top level (its ``logger`` aside), whose names do not start with ``_``. Each object
  is counted once, in the module that defines it (a package that re-exports ``Gains`` does not
  count it a second time; a constant is counted where it is assigned, its import followed).
  Private modules (``casmm._documents``, ...) count too: they are documented for maintainers.
* A function or class needs its own docstring (``obj.__doc__`` set in the definition, not one
  inherited from a base class or the dataclass-generated signature line).
* A constant (a name bound to data, such as :data:`casmm.params.PARAM_NAMES`) needs the
  comment form Sphinx autodoc reads: a ``#:`` comment on the line(s) just above the assignment,
  or a string literal right after it.
* A public class's public methods and properties (those defined in the class body; dunders aside)
  need a docstring. Rule for overrides: an override without its own docstring passes only if a
  base class documents the method *and* the override keeps the base's parameters (names, kinds and
  defaults; annotations aside), i.e. it says nothing new; an override that changes the parameters
  must document them itself.
* A public dataclass's fields (names not starting with ``_``) must each be named in the class
  docstring's ``Attributes`` or ``Parameters`` section (numpydoc: a line ``name : type`` or
  ``name`` at the start of an entry), or carry a ``#:`` comment / string literal in the class body.

Run as a script (``python tests/test_docstrings.py``) it prints the counts the issue asks for:
names, documented, documented with a unit, documented with an equation number.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib
import inspect
import logging
import pkgutil
import re
import sys
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import casmm

# A unit as the docstrings write one: "[m]", "(N m)", "(s; omit for none)", "float, rad", "in N",
# or the words "dimensionless" / "unitless"; SI and the few derived units casmm uses.
_UNIT = (r"(?:kg m\^2|kg m²|N m s/rad|N m/rad|N m s|N s/m|N m|N·m|m/s\^2|m/s²|m/s|rad/s\^2|rad/s²|rad/s|N/m|1/s|1/m|s\^-1|Hz|kg|rad"
         r"|m|N|s|J|W|samples?)")
_UNIT_RE = re.compile(
    r"\[\s*" + _UNIT + r"\b[^\]\n]*\]"                       # [m], [N m s/rad], [m, m, rad]
    r"|(?<=\s)\(" + _UNIT + r"(?=[),;])"                       # (s), (m, rad), (s; ...)
    r"|(?:,|\bin|\bunits?:?)\s+" + _UNIT + r"(?=[\s,.;)]|$)"  # "float, rad", "in N m"
    r"|\bdimensionless\b|\bunitless\b|\bSI units?\b", re.MULTILINE)
# A paper equation number as the docstrings cite one: "eq. (6)", "eqs. (12)-(14)", "condition (29)",
# "the model (14)", "of (40)"; a parenthesised number of 1-2 digits after a word, not a shape,
# Table, Figure or Section.
_EQ_RE = re.compile(r"(?<![Ss]hape)(?<!Table)(?<!Figure)(?<!Fig\.)(?<!Section)(?<!Sec\.)"
                    r"(?<=[A-Za-z.,]) \(\d{1,2}[a-z]?\)")


@dataclass(frozen=True)
class Name:
    """One public name: where it is reported, what it is and the text that documents it.

    Attributes
    ----------
    qualname : str
        ``module.name`` or ``module.Class.member`` / ``module.Class.field``.
    kind : str
        ``module``, ``function``, ``class``, ``method``, ``property``, ``field`` or ``constant``.
    doc : str
        The documenting text ("" when there is none).
    """

    qualname: str
    kind: str
    doc: str


def _modules():
    """casmm and every module under it (``casmm.__main__`` included: its entry point is guarded)."""
    return [casmm] + [importlib.import_module(info.name)
                      for info in pkgutil.walk_packages(casmm.__path__, "casmm.")]


@lru_cache(maxsize=None)
def _tree(path: str) -> ast.Module:
    return ast.parse(Path(path).read_text(encoding="utf-8"))


@lru_cache(maxsize=None)
def _lines(path: str) -> tuple[str, ...]:
    return tuple(Path(path).read_text(encoding="utf-8").splitlines())


def _assign_doc(body: list[ast.stmt], name: str, path: str) -> str | None:
    """The ``#:`` comment above, or the string literal after, the assignment of ``name`` in ``body``."""
    lines = _lines(path)
    for i, node in enumerate(body):
        targets = []
        if isinstance(node, ast.Assign):
            for t in node.targets:   # ``A, B = ...`` shares one comment, as Sphinx reads it
                elts = t.elts if isinstance(t, ast.Tuple) else [t]
                targets += [e.id for e in elts if isinstance(e, ast.Name)]
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            targets = [node.target.id]
        if name not in targets:
            continue
        comment = []
        j = node.lineno - 2
        while j >= 0 and lines[j].strip().startswith("#:"):
            comment.insert(0, lines[j].strip()[2:].strip())
            j -= 1
        if comment:
            return " ".join(comment)
        nxt = body[i + 1] if i + 1 < len(body) else None
        if (isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)):
            return nxt.value.value
        return ""
    return None


def _assigned_names(module) -> list[str]:
    """Names a module binds to data at top level (``NAME = ...``), in source order."""
    path = getattr(module, "__file__", None)
    out = []
    for node in (_tree(path).body if path else []):
        targets = node.targets if isinstance(node, ast.Assign) else (
            [node.target] if isinstance(node, ast.AnnAssign) else [])
        for t in targets:
            out += [e.id for e in (t.elts if isinstance(t, ast.Tuple) else [t]) if isinstance(e, ast.Name)]
    return out


def _constant_doc(module, name: str, seen=None) -> tuple[str, str]:
    """``(defining module, documentation)`` of a constant: assigned in ``module`` or imported into it."""
    seen = set() if seen is None else seen
    path = getattr(module, "__file__", None)
    if path is None or module.__name__ in seen:
        return module.__name__, ""
    seen.add(module.__name__)
    tree = _tree(path)
    doc = _assign_doc(tree.body, name, path)
    if doc is not None:
        return module.__name__, doc
    for node in ast.walk(tree):   # breadth first: a top-level import, else one in a function (casmm's lazy face)
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for alias in node.names:
                if (alias.asname or alias.name) == name and node.module.startswith("casmm"):
                    return _constant_doc(importlib.import_module(node.module), alias.name, seen)
    return module.__name__, ""


def _own_doc(obj) -> str:
    doc = obj.__dict__.get("__doc__") if inspect.isclass(obj) else getattr(obj, "__doc__", None)
    if inspect.isclass(obj) and dataclasses.is_dataclass(obj) and doc and doc.startswith(obj.__name__ + "("):
        return ""   # the signature line dataclasses writes when the class has no docstring
    return doc or ""


def _section_entries(doc: str) -> dict[str, str]:
    """Entries of the numpydoc ``Parameters``/``Attributes`` sections of ``doc``: name -> its text."""
    entries: dict[str, str] = {}
    lines = inspect.cleandoc(doc).splitlines() if doc else []
    in_section, current = False, []
    for k, line in enumerate(lines):
        nxt = lines[k + 1] if k + 1 < len(lines) else ""
        if re.fullmatch(r"-{3,}", nxt.strip()):
            in_section, current = line.strip() in ("Parameters", "Attributes", "Other Parameters"), []
            continue
        if not in_section or re.fullmatch(r"-{3,}", line.strip()):
            continue
        if line and not line[0].isspace():
            current = [part.strip().strip("*`") for part in line.split(":", 1)[0].split(",")]
            for name in current:
                entries[name] = line
        else:
            for name in current:
                entries[name] += "\n" + line
    return entries


def _section_names(doc: str) -> set[str]:
    """Entry names of the numpydoc ``Parameters``/``Attributes`` sections of ``doc``."""
    return set(_section_entries(doc))


def _signature(fn):
    """The parameters of ``fn`` (names, kinds, defaults); annotations aside, as they add no meaning."""
    try:
        sig = inspect.signature(fn)
    except (TypeError, ValueError):
        return None
    return tuple((q.name, q.kind, repr(q.default)) for q in sig.parameters.values())


def _member_names(cls, qual: str):
    """The public methods, properties and dataclass fields of ``cls`` with their documentation."""
    out = []
    path = inspect.getsourcefile(cls)
    fields = {f.name for f in dataclasses.fields(cls)} if dataclasses.is_dataclass(cls) else set()
    if fields:
        documented = _section_entries(_own_doc(cls))
        body = None
        for node in ast.walk(_tree(path)):
            if isinstance(node, ast.ClassDef) and node.name == cls.__name__:
                body = node.body
                break
        for f in dataclasses.fields(cls):
            if f.name.startswith("_"):
                continue
            doc = documented[f.name] if f.name in documented else ((_assign_doc(body, f.name, path) or "") if body else "")
            out.append(Name(f"{qual}.{f.name}", "field", doc))
    for attr, value in cls.__dict__.items():
        if attr.startswith("_") or attr in fields:
            continue
        if isinstance(value, property):
            out.append(Name(f"{qual}.{attr}", "property", value.__doc__ or ""))
            continue
        fn = value.__func__ if isinstance(value, (classmethod, staticmethod)) else value
        if not inspect.isfunction(fn):
            continue
        doc = fn.__doc__ or ""
        if not doc:
            for base in cls.__mro__[1:]:
                base_value = base.__dict__.get(attr)
                if base_value is None:
                    continue
                base_fn = base_value.__func__ if isinstance(base_value, (classmethod, staticmethod)) else base_value
                base_doc = getattr(base_fn, "__doc__", None)
                if base_doc and _signature(base_fn) == _signature(fn):
                    doc = base_doc
                break
        out.append(Name(f"{qual}.{attr}", "method", doc))
    return out


@lru_cache(maxsize=None)
def public_names() -> tuple[Name, ...]:
    """Every public name of casmm, each once, with its documenting text."""
    names: list[Name] = []
    counted: set[int] = set()
    counted_constants: set[str] = set()
    for module in _modules():
        mname = module.__name__
        names.append(Name(mname, "module", module.__doc__ or ""))
        if hasattr(module, "__all__"):
            exported = list(module.__all__)
        else:
            exported = [k for k, v in vars(module).items()
                        if not k.startswith("_") and (inspect.isfunction(v) or inspect.isclass(v))
                        and getattr(v, "__module__", None) == mname]
            # a module's ``logger = logging.getLogger(__name__)`` is plumbing (issue 29's logging), not API
            exported += [k for k in _assigned_names(module) if not k.startswith("_") and k not in exported
                         and not isinstance(getattr(module, k, None), logging.Logger)]
        for attr in exported:
            obj = getattr(module, attr)
            if inspect.ismodule(obj):
                continue   # a subpackage listed in __all__ is counted as a module
            if callable(obj) and hasattr(obj, "__wrapped__") and not inspect.isclass(obj):
                obj = inspect.unwrap(obj)   # an lru_cache'd function: documented by the def it wraps
            if inspect.isfunction(obj) or inspect.isclass(obj):
                if id(obj) in counted:
                    continue
                counted.add(id(obj))   # named by its defining module, whichever package re-exports it
                qual = f"{obj.__module__}.{obj.__qualname__}"
                names.append(Name(qual, "class" if inspect.isclass(obj) else "function", _own_doc(obj)))
                if inspect.isclass(obj):
                    names.extend(_member_names(obj, qual))
            else:
                where, doc = _constant_doc(module, attr)
                qual = f"{where}.{attr}"
                if qual not in counted_constants:   # a re-exported constant: counted where assigned
                    counted_constants.add(qual)
                    names.append(Name(qual, "constant", doc))
    return tuple(names)


def _counts(names):
    documented = [n for n in names if n.doc.strip()]
    return {"names": len(names), "documented": len(documented),
            "with_unit": sum(bool(_UNIT_RE.search(n.doc)) for n in documented),
            "with_equation": sum(bool(_EQ_RE.search(n.doc)) for n in documented)}


def test_every_module_has_a_docstring():
    missing = [n.qualname for n in public_names() if n.kind == "module" and not n.doc.strip()]
    assert not missing, f"modules without a docstring: {missing}"


def test_every_public_name_has_a_docstring():
    missing = [f"{n.kind} {n.qualname}" for n in public_names() if n.kind != "module" and not n.doc.strip()]
    assert not missing, f"{len(missing)} public names without documentation:\n" + "\n".join(missing)


def test_the_enumeration_sees_what_it_should():
    # guards the counter itself: known names of each kind are found, re-exports are counted once
    quals = [n.qualname for n in public_names()]
    assert "casmm.params.RobotParams" in quals and "casmm.RobotParams" not in quals
    assert quals.count("casmm.params.PARAM_NAMES") == 1
    assert "casmm.params.RobotParams.m_p" in quals                     # a dataclass field
    assert "casmm.model.robot.MobileManipulator.ee_position" in quals  # a method
    assert "casmm.cli" in quals and "casmm.commands.simulate" in quals  # modules
    assert len(quals) == len(set(quals))


@dataclass(frozen=True)
class _Documented:
    """A record for the checks below.

    Attributes
    ----------
    a : float
        Documented [m].
    """

    a: float = 0.0
    b: float = 0.0
    #: documented by a comment in the class body
    c: float = 0.0


class _Base:
    def run(self, x, y=1):
        """Documented once."""


class _Same(_Base):
    def run(self, x, y=1):   # same parameters: inherits the base's docstring
        return x


class _Changed(_Base):
    def run(self, x, y=1, z=2):   # a new parameter: must say what it is
        return x


def test_fields_and_overrides_follow_the_stated_rules():
    def doc(cls, name):
        return {n.qualname.rsplit(".", 1)[1]: n.doc for n in _member_names(cls, cls.__name__)}[name]

    assert "Documented [m]" in doc(_Documented, "a")
    assert doc(_Documented, "b") == ""                         # a field no section names
    assert "comment" in doc(_Documented, "c")
    assert doc(_Same, "run") == "Documented once."
    assert doc(_Changed, "run") == ""


def test_a_removed_docstring_is_reported(monkeypatch):
    from casmm.params import RobotParams

    public_names.cache_clear()
    monkeypatch.setattr(RobotParams.to_dict, "__doc__", None)
    try:
        missing = [n.qualname for n in public_names() if not n.doc.strip()]
    finally:
        public_names.cache_clear()
    assert "casmm.params.RobotParams.to_dict" in missing


def test_the_counters_recognise_units_and_equations():
    assert _UNIT_RE.search("x : float\n    Position of the tip [m].")
    assert _UNIT_RE.search("tau : ndarray, shape (5,)\n    Joint torques, in N m.")
    assert _UNIT_RE.search("alpha : float\n    Gain, dimensionless.")
    assert _UNIT_RE.search("q : ndarray\n    Configuration [m, m, rad, rad, rad].")
    assert _UNIT_RE.search("f_1 : float\n    Friction [N m s/rad].") and _UNIT_RE.search("Step (s).")
    assert not _UNIT_RE.search("Returns the number of samples in a list.")
    assert not _UNIT_RE.search("x : ndarray\n    Indices [k, k+1] of a mean [mean].")
    assert _EQ_RE.search("The reduced inertia of eq. (14).") and _EQ_RE.search("condition (29)")
    assert _EQ_RE.search("M_j, C_j of (6)") and _EQ_RE.search("the reduced model (14).")
    assert not _EQ_RE.search("Table (6)") and not _EQ_RE.search("an array of shape (5)")
    assert not _EQ_RE.search("Table 6 (2022)")


def test_section_parser_reads_numpydoc_entries():
    doc = """Summary.

    Parameters
    ----------
    a, b : float
        Two numbers [m].
    c
        Untyped.

    Returns
    -------
    d : float
    """
    assert _section_names(doc) == {"a", "b", "c"}


if __name__ == "__main__":
    names = public_names()
    print(_counts(names))
    for kind in ("module", "function", "class", "method", "property", "field", "constant"):
        sub = [n for n in names if n.kind == kind]
        print(kind, _counts(sub))
    if "-v" in sys.argv:
        for n in names:
            if not n.doc.strip():
                print("MISSING", n.kind, n.qualname)
