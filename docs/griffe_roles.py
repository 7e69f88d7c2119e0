"""Griffe extension (mkdocs.yml, ``extensions:``): Sphinx roles in docstrings become cross-references.

mpcq's numpydoc docstrings name other objects with Sphinx roles
(``:class:`~mpcq.common.errors.MpcqInputError```, ``:meth:`solve```), which Markdown would print
literally. Each role is rewritten into an mkdocs-autorefs reference: a link where the target is
documented in the site, its name in code where it is not (an optional reference: a private helper
named in a docstring does not fail ``mkdocs build --strict``). Relative targets are resolved the way
Sphinx does: in the object's own scope, then its parents', then through the names its module
imports.
"""

from __future__ import annotations

import html
import re

import griffe

__all__ = ["SphinxRoles"]

_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|attr|data|exc|obj|const):`([^`]+)`")
_TITLED = re.compile(r"^(?P<title>.+?)\s*<(?P<target>[^<>]+)>$")


class SphinxRoles(griffe.Extension):
    """Rewrite Sphinx roles in every docstring of the loaded package."""

    def on_package(self, *, pkg: griffe.Module, **kwargs) -> None:
        for obj in _walk(pkg):
            doc = obj.docstring
            if doc is not None and ":" in doc.value:
                doc.value = _ROLE.sub(lambda match, o=obj: _reference(match.group(1), o, pkg), doc.value)


def _walk(obj):
    yield obj
    for member in obj.members.values():
        if not member.is_alias:
            yield from _walk(member)


def _reference(text: str, obj, pkg) -> str:
    text = text.strip()
    if titled := _TITLED.match(text):
        title, target = titled["title"], titled["target"]
    else:
        target = text.lstrip("~")
        title = target.rsplit(".", 1)[-1] if text.startswith("~") else target
    identifier = _resolve(target.lstrip("."), obj, pkg) or target
    shown = f"<code>{html.escape(title)}</code>"
    return f'<autoref identifier="{html.escape(identifier)}" optional>{shown}</autoref>'


def _resolve(target: str, obj, pkg) -> str | None:
    """The full path of ``target`` as seen from ``obj``, or None when it names nothing loaded."""
    candidates = [target] if target.startswith(f"{pkg.name}.") else []
    scope = obj
    while scope is not None:
        candidates.append(f"{scope.path}.{target}")
        if scope.is_module:
            head, _, rest = target.partition(".")
            if head in scope.imports:
                candidates.append(".".join(filter(None, [scope.imports[head], rest])))
        scope = scope.parent
    for path in candidates:
        found = _lookup(path, pkg)
        if found is not None:
            return found
    return None


def _lookup(path: str, pkg) -> str | None:
    if path == pkg.name:
        return path
    if not path.startswith(f"{pkg.name}."):
        return None
    try:
        found = pkg[path[len(pkg.name) + 1 :]]
    except (KeyError, griffe.AliasResolutionError, griffe.CyclicAliasError):
        return None
    try:
        return found.final_target.path if found.is_alias else found.path
    except (griffe.AliasResolutionError, griffe.CyclicAliasError):
        return found.path
