"""The numpydoc docstrings match the code (after python-control's ``tests/docstrings_test.py``).

For every public function, method and class of the package:

* a ``Parameters`` section names exactly the signature's parameters (``self``/``cls`` aside), in
  order: a renamed, added or removed argument without its docstring fails here;
* a frozen or plain dataclass with an ``Attributes`` section documents every field, and documents
  only fields or properties.

Names may be grouped (``min_altitude_m, max_altitude_m : float``). Objects without the section
are not checked: not every helper needs one.
"""

from __future__ import annotations

import dataclasses
import importlib
import inspect
import pkgutil
import re

import pytest

import swarmctl

_HEADER = re.compile(r"^(\s*)(Parameters|Attributes)\n\1-{3,}\n", re.M)
_ENTRY = re.compile(r"^(\*{0,2}[A-Za-z_][\w]*(?:\s*,\s*\*{0,2}[A-Za-z_][\w]*)*)\s*(?::|$)")


def _modules():
    for info in pkgutil.walk_packages(swarmctl.__path__, "swarmctl."):
        yield importlib.import_module(info.name)


def section(doc: str, name: str) -> list[str] | None:
    """The names documented in section ``name`` of a numpydoc docstring (None: no such section)."""
    doc = inspect.cleandoc(doc)
    for m in _HEADER.finditer(doc):
        if m.group(2) != name:
            continue
        body = doc[m.end():]
        names: list[str] = []
        for line in body.splitlines():
            if not line.strip():
                continue
            if line.startswith((" ", "\t")):  # an entry's description
                continue
            if re.match(r"^\w[\w ]*\n?$", line) and body.split(line, 1)[1].lstrip("\n").startswith("---"):
                break  # the next section
            em = _ENTRY.match(line)
            if em is None:
                break
            names += [n.strip() for n in em.group(1).split(",")]
        return names
    return None


def _public_objects():
    seen = set()
    for mod in _modules():
        for name, obj in vars(mod).items():
            if name.startswith("_") or getattr(obj, "__module__", None) != mod.__name__ or id(obj) in seen:
                continue
            seen.add(id(obj))
            if inspect.isfunction(obj):
                yield f"{mod.__name__}.{name}", obj
            elif inspect.isclass(obj):
                yield f"{mod.__name__}.{name}", obj
                for mname, meth in vars(obj).items():
                    if inspect.isfunction(meth) and (not mname.startswith("_") or mname == "__init__"):
                        yield f"{mod.__name__}.{name}.{mname}", meth


def _signature_names(func) -> list[str]:
    out = []
    for p in inspect.signature(func).parameters.values():
        if p.name in ("self", "cls"):
            continue
        prefix = {inspect.Parameter.VAR_POSITIONAL: "*", inspect.Parameter.VAR_KEYWORD: "**"}.get(p.kind, "")
        out.append(prefix + p.name)
    return out


def _cases():
    params, attrs = [], []
    for qual, obj in _public_objects():
        if inspect.isclass(obj):
            doc = obj.__doc__ or ""
            if "Parameters" in doc and section(doc, "Parameters") is not None and "__init__" in vars(obj):
                params.append(pytest.param(qual, vars(obj)["__init__"], doc, id=qual))
            if dataclasses.is_dataclass(obj) and section(doc, "Attributes") is not None:
                attrs.append(pytest.param(qual, obj, id=qual))
        elif obj.__doc__ and section(obj.__doc__, "Parameters") is not None:
            params.append(pytest.param(qual, obj, obj.__doc__, id=qual))
    return params, attrs


PARAMS, ATTRS = _cases()


def test_the_parser_reads_grouped_names_and_stops_at_the_next_section():
    doc = """Summary.

    Parameters
    ----------
    a, b : float
        Two numbers [m].
    *args : object
        More.

    Returns
    -------
    float
    """
    assert section(doc, "Parameters") == ["a", "b", "*args"]
    assert section(doc, "Attributes") is None


def test_every_module_is_checked():
    assert len(PARAMS) > 50 and len(ATTRS) > 10, (len(PARAMS), len(ATTRS))


@pytest.mark.parametrize(("qual", "func", "doc"), PARAMS)
def test_parameters_section_matches_the_signature(qual, func, doc):
    documented = section(doc, "Parameters")
    # a dataclass's state fields (documented as attributes only) are in its generated __init__ too
    state = set(section(doc, "Attributes") or ()) - set(documented)
    actual = [n for n in _signature_names(func) if n not in state and not n.startswith("_")]
    assert documented == actual, f"{qual}: documented {documented}, signature {actual}"


@pytest.mark.parametrize(("qual", "cls"), ATTRS)
def test_attributes_section_matches_the_dataclass(qual, cls):
    documented = (section(cls.__doc__, "Parameters") or []) + section(cls.__doc__, "Attributes")
    fields = [f.name for f in dataclasses.fields(cls) if not f.name.startswith("_")]
    properties = [n for n, v in inspect.getmembers(cls) if isinstance(v, property)]
    assigned = set(re.findall(r"self\.(\w+)\s*=", inspect.getsource(cls)))  # e.g. in __post_init__
    missing = [f for f in fields if f not in documented]
    unknown = [n for n in documented if n not in fields and n not in properties and n not in assigned]
    assert not missing and not unknown, f"{qual}: undocumented fields {missing}, documented but absent {unknown}"
