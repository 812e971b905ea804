"""A griffe extension for the API reference: render the docstrings' Sphinx markup as Markdown.

jmpc's docstrings are Google style with Sphinx cross-reference roles (``:func:`name```,
``:class:`~pkg.mod.Name```) and reST literal-block markers (``Example::``). mkdocstrings renders
Markdown, where those show up verbatim; this rewrites them before parsing, on the docstring
text only (the modules are not changed): a role becomes inline code of its target (the last
component where the target starts with ``~``, as Sphinx shows it), and a trailing ``::`` a
single ``:`` (the indented block after it is then a Markdown code block).

Loaded by ``mkdocs.yml`` (``plugins: mkdocstrings: handlers: python: options: extensions``).
"""
from __future__ import annotations

import re

import griffe

ROLE = re.compile(r":(?:py:)?(?:func|class|meth|mod|attr|data|obj|exc|const):`(~?)([^`]+)`")
LITERAL = re.compile(r"(\S)::[ \t]*$", re.MULTILINE)


def _role(match: re.Match) -> str:
    short, target = match.groups()
    return f"`{target.rsplit('.', 1)[-1] if short else target}`"


def markdown_of(text: str) -> str:
    """The docstring ``text`` with Sphinx roles and ``::`` literal markers made Markdown."""
    return LITERAL.sub(r"\1:", ROLE.sub(_role, text))


class SphinxRoles(griffe.Extension):
    """Rewrite every docstring as its object is created (modules, classes, functions, attributes)."""

    def on_instance(self, *, obj, **kwargs) -> None:
        if obj.docstring is not None:
            obj.docstring.value = markdown_of(obj.docstring.value)
