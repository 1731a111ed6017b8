"""Griffe extension for the API reference: Sphinx roles in the docstrings become cross-references.

The numpydoc docstrings of flexpath name other objects with Sphinx roles
(``:class:`Path```, ``:func:`~flexpath.io.atomic_path```, ``:mod:`.table```,
``:meth:`save <flexpath.controller.feedforward.FeedforwardController.save>```).  Markdown has
no such roles, so before mkdocstrings renders a docstring each role becomes an autorefs
cross-reference ``[`text`][target]``:

* ``~a.b.C`` shows ``C`` and links ``a.b.C``; ``text <target>`` shows ``text``;
* a fully qualified flexpath name links where the object is defined (a re-export such as
  ``flexpath.robot.RobotParams`` is followed to ``flexpath.robot.params.RobotParams``);
* a leading ``.`` (``.table``: a module of this package) is dropped, so the name is looked up
  from the docstring's own scope (``scoped_crossrefs`` in ``mkdocs.yml``), like every name
  that is not fully qualified;
* names outside flexpath (numpy, scipy, matplotlib, builtins) are shown as code: no
  inventory is loaded, the build runs offline; so are private names (``_helper``), which the
  reference does not show.

Attributes documented Sphinx-style by ``#:`` comments get those comments as their docstring.

A name that resolves nowhere is a warning, so ``mkdocs build --strict`` fails on a stale
reference.  Roles inside literal blocks (after ``::``, indented) are left as they are.
Loaded by ``mkdocs.yml`` (``extensions: [docs/sphinx_roles.py]``); not part of the package.
"""

from __future__ import annotations

import builtins
import re

import griffe

#: ``:role:`content``` for the roles the docstrings use.
ROLE = re.compile(r":(?:py:)?(mod|class|func|meth|data|attr|exc|obj|const):`([^`]+)`")
#: ``text <target>`` inside a role.
EXPLICIT = re.compile(r"^(.*?)\s*<([^>]+)>$", re.DOTALL)


#: Roots of names outside flexpath: shown as code, not linked (no inventory is loaded offline).
EXTERNAL = ("numpy", "np", "scipy", "matplotlib", "pinocchio", "h5py", "dask", "pandas", "pyarrow")


def _canonical(target: str, pkg: griffe.Module | None) -> str:
    """A fully qualified flexpath name as the path where it is defined (re-exports followed)."""
    if pkg is None or not target.startswith(pkg.name + "."):
        return target
    try:
        obj = pkg[target[len(pkg.name) + 1 :]]
        return obj.final_target.path if obj.is_alias else obj.path
    except (KeyError, griffe.AliasResolutionError, griffe.CyclicAliasError):
        return target


def _reference(match: re.Match, pkg: griffe.Module | None = None) -> str:
    """One role as a Markdown cross-reference ``[`text`][target]``."""
    content = match.group(2).strip()
    explicit = EXPLICIT.match(content)
    if explicit:
        text, target = explicit.group(1), explicit.group(2)
    elif content.startswith("~"):
        target = content[1:]
        text = target.rsplit(".", 1)[-1]
    else:
        text = target = content
    target = target.lstrip(".").removesuffix("()")
    text = text.lstrip(".") if text.startswith(".") and not explicit else text
    private = any(part.startswith("_") for part in target.split("."))
    if private or target.split(".", 1)[0] in EXTERNAL or target in dir(builtins):
        return f"`{text}`"
    return f"[`{text}`][{_canonical(target, pkg)}]"


def convert(text: str, pkg: griffe.Module | None = None) -> str:
    """The docstring ``text`` with its roles as cross-references, literal blocks untouched."""
    out, literal_indent = [], None
    for line in text.split("\n"):
        indent = len(line) - len(line.lstrip())
        if literal_indent is not None:
            if line.strip() and indent <= literal_indent:
                literal_indent = None
            else:
                out.append(line)
                continue
        out.append(ROLE.sub(lambda m: _reference(m, pkg), line))
        if line.rstrip().endswith("::"):
            literal_indent = indent
    return "\n".join(out)


def _comment_docstring(obj: griffe.Object) -> str | None:
    """The ``#:`` comment lines just above an attribute, or ``#:`` at the end of its line."""
    try:
        lines = obj.lines_collection[obj.filepath]
    except (KeyError, TypeError):
        return None
    if not obj.lineno or not lines:
        return None
    first = lines[obj.lineno - 1]
    if "#:" in first:
        return first.split("#:", 1)[1].strip()
    above, i = [], obj.lineno - 2
    while i >= 0 and lines[i].lstrip().startswith("#:"):
        above.insert(0, lines[i].lstrip()[2:].strip())
        i -= 1
    return "\n".join(above) or None


class SphinxRoles(griffe.Extension):
    """Rewrites the roles of every docstring griffe loads (:func:`convert`)."""

    def on_attribute_instance(self, *, attr: griffe.Attribute, **kwargs) -> None:  # noqa: ARG002
        """Give an attribute documented by ``#:`` comments (Sphinx style) that docstring."""
        if attr.docstring is None and (text := _comment_docstring(attr)):
            attr.docstring = griffe.Docstring(text, parent=attr, lineno=attr.lineno)

    def on_package(self, *, pkg: griffe.Module, **kwargs) -> None:  # noqa: ARG002
        """Convert every docstring of the package once it is loaded."""
        for obj in _walk(pkg):
            if obj.docstring is not None:
                obj.docstring.value = convert(obj.docstring.value, pkg)


def _walk(obj: griffe.Object):
    """``obj`` and every object defined in it (aliases left out)."""
    yield obj
    for member in obj.members.values():
        if not member.is_alias:
            yield from _walk(member)
