"""A griffe extension for the site's API pages (mkdocs.yml loads it): felis's docstrings use
reStructuredText's roles (:class:`Agent`) and literal blocks (a paragraph ending in ``::``),
which ``help()`` and editors show as they are; the site's Markdown shows them as code."""

from __future__ import annotations

import re
from typing import Any

import griffe

ROLE = re.compile(r":(?:py:)?(?:class|func|meth|attr|mod|data|exc|obj|const):`~?([^`]+)`")
LITERAL = re.compile(r"::$", re.M)


def markdown(docstring: str) -> str:
    """The docstring with each role as a code span and each ``::`` as a plain colon (the
    indented block after it is code in Markdown too)."""
    return LITERAL.sub(":", ROLE.sub(r"`\1`", docstring))


class RestructuredTextRoles(griffe.Extension):
    def on_instance(self, *, obj: Any, **kwargs: Any) -> None:
        if obj.docstring is not None:
            obj.docstring.value = markdown(obj.docstring.value)
