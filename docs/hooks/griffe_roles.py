"""Griffe extension: Sphinx roles in docstrings rendered as inline code.

The docstrings are reST-flavoured prose: ``double backticks`` (code in Markdown too) and roles
such as :func:`jgppn.mazes.generate_mazes`. Markdown has no roles, so each role becomes a
code span of its target (a leading ``~`` keeps only the last dotted component, as in Sphinx).
"""

from __future__ import annotations

import re

import griffe

_ROLE = re.compile(r":(?:py:)?(?:func|class|data|mod|meth|attr|obj|exc|const):`(~?)([^`]+)`")


def _code(match: re.Match) -> str:
    target = match.group(2)
    return f"`{target.rsplit('.', 1)[-1] if match.group(1) else target}`"


class SphinxRoles(griffe.Extension):
    def on_instance(self, *, obj: griffe.Object, **kwargs) -> None:
        if obj.docstring is not None:
            obj.docstring.value = _ROLE.sub(_code, obj.docstring.value)
