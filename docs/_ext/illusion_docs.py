"""Sphinx directives of the illusion site: pages written from the code, at build time.

``api/*.rst`` (written when the build starts) and ``.. illusion-modules:: MODULE ...``
    One page per module beside the package's ``__init__`` and per subpackage, found by walking
    the package (so a new module is in the API reference without an edit here); each module an
    ``automodule`` of its documented members.

``.. scenario-reference::``
    The scenario file's fields, one table per section, from the pydantic models of
    :mod:`illusion.config.scenario` (type, default, bounds, description), and the registered
    parts (:mod:`illusion.registry`) with the fields each uses and its own schema. Nothing is
    copied by hand: a field added to the schema appears here at the next build.
"""

from __future__ import annotations

import functools
import importlib
import inspect
import pkgutil
import types
import typing
from pathlib import Path
from typing import Any

import annotated_types
from docutils import nodes
from docutils.statemachine import StringList
from pydantic import BaseModel
from pydantic_core import PydanticUndefined
from sphinx.application import Sphinx
from sphinx.util.docutils import SphinxDirective
from sphinx.util.nodes import nested_parse_with_titles

# --- the API reference ---------------------------------------------------------------------


def module_names(package: str) -> list[str]:
    """``package`` and every module below it, sorted (``__main__`` modules left out: they run
    the program when imported)."""
    root = importlib.import_module(package)
    found = [package]
    for info in pkgutil.walk_packages(getattr(root, "__path__", []), prefix=f"{package}."):
        if info.name.rsplit(".", 1)[-1] != "__main__":
            found.append(info.name)
    return sorted(found)


def api_pages(package: str = "illusion") -> dict[str, list[str]]:
    """The API reference's pages: ``{page name: the modules it documents}``, one page for the
    package itself, one per module beside it, one per subpackage with all its modules."""
    root = importlib.import_module(package)
    pages = {package: [package]}
    for info in pkgutil.iter_modules(root.__path__, prefix=f"{package}."):
        if info.name.rsplit(".", 1)[-1] != "__main__":
            pages[info.name] = module_names(info.name) if info.ispkg else [info.name]
    return pages


def write_api_pages(app: Sphinx) -> None:
    """Write ``api/NAME.rst`` for each of :func:`api_pages` into the source folder (git
    ignores it), before the build reads its sources; pages of modules gone are removed."""
    folder = Path(app.srcdir) / "api"
    folder.mkdir(exist_ok=True)
    wanted = {}
    for page, modules in api_pages().items():
        title = f"``{page}``"
        text = [title, "=" * len(title), ""]
        if modules[1:]:
            text += [f"The package ``{page}`` and its modules.", ""]
        text += [f".. illusion-modules:: {' '.join(modules)}", ""]
        wanted[f"{page}.rst"] = "\n".join(text)
    for old in folder.glob("*.rst"):
        if old.name not in wanted:
            old.unlink()
    for name, text in wanted.items():
        path = folder / name
        if not path.exists() or path.read_text(encoding="utf-8") != text:
            path.write_text(text, encoding="utf-8")


class ModulesDirective(SphinxDirective):
    """``.. illusion-modules:: illusion.sweeps illusion.sweeps.cases ...``: an ``automodule``
    section per module named (the page's first module without a section title of its own)."""

    required_arguments = 1
    optional_arguments = 100

    def run(self) -> list[nodes.Node]:
        lines: list[str] = []
        names = [self.arguments[0], *self.arguments[1:]]
        for i, name in enumerate(names):
            if i:
                lines += [name, "-" * len(name), ""]
            lines += [f".. automodule:: {name}", ""]
        return self._parse(lines)

    def _parse(self, lines: list[str]) -> list[nodes.Node]:
        holder = nodes.section()
        holder.document = self.state.document
        nested_parse_with_titles(
            self.state, StringList(lines, source=self.get_source_info()[0]), holder
        )
        return holder.children


# --- the scenario reference ------------------------------------------------------------------

_SCALARS = {float: "number", int: "integer", str: "string", bool: "boolean", Any: "any"}


def type_text(annotation: Any) -> str:
    """A pydantic field's annotation in the words of a TOML file: ``number``,
    ``[number, number]``, ``array of numbers``, ``table``."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin is typing.Annotated:
        return type_text(args[0])
    if origin in (typing.Union, types.UnionType):
        kept = [a for a in args if a is not type(None)]
        return " or ".join(dict.fromkeys(type_text(a) for a in kept))
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            item = type_text(args[0])
            return f"array of {item}s" if item in _SCALARS.values() else f"array of {item}"
        return "[" + ", ".join(type_text(a) for a in args) + "]"
    if origin is dict or annotation is dict:
        return "table"
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return "table"
    if annotation in _SCALARS:
        return _SCALARS[annotation]
    return getattr(annotation, "__name__", str(annotation))


def bounds_text(info: Any) -> str:
    """The field's ``gt``/``ge``/``lt``/``le`` constraints, e.g. ``> 0, <= 10``."""
    signs = {"gt": ">", "ge": ">=", "lt": "<", "le": "<="}
    out = []
    for meta in info.metadata:
        if isinstance(meta, annotated_types.BaseMetadata):
            for attr, sign in signs.items():
                bound = getattr(meta, attr, None)
                if bound is not None:
                    out.append(
                        f"{sign} {bound:g}" if isinstance(bound, float) else f"{sign} {bound}"
                    )
    return ", ".join(out)


def default_text(info: Any) -> str:
    """The field's default as TOML would write it; ``required`` when it has none."""
    if info.default_factory is not None:
        value = info.default_factory()
    elif info.default is PydanticUndefined:
        return "required"
    else:
        value = info.default
    if value is None:
        return "none"
    if isinstance(value, BaseModel):
        return "(its table's defaults)"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, tuple):
        return "[" + ", ".join(str(v) for v in value) + "]" if value else "[]"
    if isinstance(value, dict):
        return "{}"
    return f"{value}"


def literal(text: str) -> str:
    """``text`` as an inline literal of reStructuredText (empty text stays empty)."""
    return f"``{text}``" if text else ""


def _names_part(key: str) -> str | None:
    """The registry kind whose part the dotted ``key`` names (``receiver.model``: receiver;
    ``receiver.law``, the receiver's model of the law: law), else None."""
    from illusion import registry

    named = {section_key: kind for kind, section_key in registry.KINDS.items()}
    return named.get(key, "law" if key == "receiver.law" else None)


def field_rows(model: type[BaseModel], prefix: str, skip: tuple[str, ...] = ()) -> list[list[str]]:
    """One row per field of ``model``: the dotted key, type, default, bounds, description
    (for a key that names a part, the registered names)."""
    from illusion import registry

    rows = []
    for name, info in model.model_fields.items():
        if name in skip or info.exclude:
            continue
        description = info.description or ""
        kind = _names_part(f"{prefix}{name}")
        if kind is not None:
            names = ", ".join(f"``{n}``" for n in registry.names(kind))
            description = (f"{description}; " if description else "") + (
                f"a registered {kind}: {names} (see :ref:`the {kind} parts <parts-{kind}>`)"
            )
        rows.append(
            [
                literal(f"{prefix}{name}"),
                type_text(info.annotation),
                literal(default_text(info)),
                literal(bounds_text(info)),
                description.replace("|", "\\|"),
            ]
        )
    return rows


def list_table(header: list[str], rows: list[list[str]], widths: str) -> list[str]:
    """A ``list-table`` directive of reStructuredText."""
    lines = [".. list-table::", "   :header-rows: 1", f"   :widths: {widths}", ""]
    for row in [header, *rows]:
        for i, cell in enumerate(row):
            text = " ".join(str(cell).split()) or " "
            lines.append(f"   {'*' if i == 0 else ' '} - {text}")
    return [*lines, ""]


def heading(text: str, underline: str) -> list[str]:
    return [text, underline * len(text), ""]


def scenario_reference_lines() -> list[str]:
    """The reStructuredText of the scenario reference, from the schema and the registry."""
    from illusion import registry
    from illusion.config import scenario as schema

    header = ["key", "type", "default", "bounds", "description"]
    widths = "18 14 12 10 46"
    lines: list[str] = []
    top = schema.Scenario.model_fields
    lines += heading("The file's top level", "-")
    lines += list_table(
        header,
        field_rows(
            schema.Scenario,
            "",
            skip=tuple(n for n, f in top.items() if _section_model(f.annotation) is not None),
        ),
        widths,
    )
    for name, info in top.items():
        model = _section_model(info.annotation)
        if model is None:
            continue
        title = f"[[{name}]]" if typing.get_origin(info.annotation) is tuple else f"[{name}]"
        lines += heading(title, "-")
        doc = (model.__doc__ or "").strip().split("\n\n")[0]
        lines += [_plain_doc(doc), ""]
        lines += list_table(header, field_rows(model, f"{name}."), widths)
        for sub, sub_info in model.model_fields.items():
            inner = _section_model(sub_info.annotation)
            if inner is not None:
                lines += heading(f"{name}.{sub}", "~")
                lines += [_plain_doc((inner.__doc__ or "").strip()), ""]
                lines += list_table(header, field_rows(inner, f"{name}.{sub}."), widths)
    lines += heading("The registered parts", "-")
    lines += [
        "Each part is named by its section's key; the shared fields it reads are listed under "
        "*uses* (a shared field given to a part that does not use it draws a warning), the "
        "fields it needs under *requires*, and its own fields, checked by its own schema, "
        "below the table.",
        "",
    ]
    for kind, key in registry.KINDS.items():
        parts = registry.components(kind)
        lines += [f".. _parts-{kind}:", ""]
        lines += heading(f"{kind} (``{key}``)", "~")
        rows = [
            [
                literal(p.name),
                _summary_text(p.summary),
                ", ".join(literal(u) for u in p.uses),
                ", ".join(literal(r) for r in p.requires),
                ", ".join(literal(f) for f in p.own_fields),
            ]
            for p in parts
        ]
        lines += list_table(
            ["name", "what it is", "uses", "requires", "own fields"], rows, "14 50 12 12 12"
        )
        for p in parts:
            if p.schema is not None and p.schema.model_fields:
                lines += [f"Own fields of ``{p.name}``:", ""]
                section = key.split(".")[0]
                lines += list_table(header, field_rows(p.schema, f"{section}."), widths)
    return lines


def _section_model(annotation: Any) -> type[BaseModel] | None:
    """The pydantic model of a field that is a table (or an array of tables), else None."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in typing.get_args(annotation):
        found = _section_model(arg)
        if found is not None:
            return found
    return None


def _summary_text(text: str) -> str:
    """A part's one-line summary as reStructuredText: its single-backtick names literal."""
    import re

    return re.sub(r"(?<!`)`([^`]+)`(?!`)", r"``\1``", text).replace("|", "\\|")


def _plain_doc(text: str) -> str:
    """A docstring paragraph with its Sphinx roles made literal text (the reference names
    the fields, not the code)."""
    import re

    return re.sub(r":[a-z:]+:`~?([^`]+)`", r"``\1``", " ".join(text.split()))


class ScenarioReferenceDirective(ModulesDirective):
    """``.. scenario-reference::``: the tables of every scenario field and part."""

    required_arguments = 0

    def run(self) -> list[nodes.Node]:
        return self._parse(scenario_reference_lines())


def attribute_types_as_text(app, what, name, obj, options, lines: list[str]) -> None:
    """After napoleon: an ``.. attribute::``'s ``:type: (m, 2) array`` (which the Python
    domain would read as references to classes named ``m``, ``2`` and ``array``) becomes the
    first words of its description; an attribute that is also a documented property of the
    class (documented again by autodoc) is not indexed twice."""

    def indent_of(line: str) -> int:
        return len(line) - len(line.lstrip())

    # An attribute's or a constant's own docstring ("Deepest nesting (...): text"): napoleon
    # reads the words before the first colon as its type; they are put back as written.
    tops = [k for k, line in enumerate(lines) if line.startswith(":type: ")]
    if tops:
        kind = lines[tops[0]][len(":type: ") :]
        for k in reversed(tops):
            del lines[k]
        body = [k for k, line in enumerate(lines) if line.strip() and not line.startswith(":")]
        if body:
            lines[body[0]] = f"{kind}: {lines[body[0]]}"
        else:
            lines.insert(0, kind)
    i = 0
    while i < len(lines):
        stripped = lines[i].strip()
        if not stripped.startswith(".. attribute:: "):
            i += 1
            continue
        own = indent_of(lines[i])
        end = i + 1
        while end < len(lines) and (not lines[end].strip() or indent_of(lines[end]) > own):
            end += 1
        block = list(range(i + 1, end))
        kinds = [k for k in block if lines[k].strip().startswith(":type: ")]
        kind = lines[kinds[0]].strip()[len(":type: ") :] if kinds else None
        body = [k for k in block if lines[k].strip() and not lines[k].strip().startswith(":")]
        if kind is not None and body:
            k = body[0]
            lines[k] = f"{lines[k][: indent_of(lines[k])]}*{kind}*: {lines[k].strip()}"
        elif kind is not None:
            lines.insert(end, "")
            lines.insert(end + 1, f"{' ' * (own + 3)}*{kind}*")
        for k in reversed(kinds):
            del lines[k]
        member = inspect.getattr_static(obj, stripped.split()[-1], None)
        if isinstance(member, (property, functools.cached_property)) and member.__doc__:
            lines.insert(i + 1, f"{' ' * (own + 3)}:no-index:")
        i += 1


def setup(app: Sphinx) -> dict[str, Any]:
    app.setup_extension("sphinx.ext.napoleon")
    app.connect("builder-inited", write_api_pages)
    app.connect("autodoc-process-docstring", attribute_types_as_text, priority=600)
    app.add_directive("illusion-modules", ModulesDirective)
    app.add_directive("scenario-reference", ScenarioReferenceDirective)
    return {"parallel_read_safe": True, "parallel_write_safe": True, "version": "1"}
