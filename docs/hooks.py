"""MkDocs hook of the documentation site (mkdocs.yml `hooks`).

The package's docstrings cross-reference in reStructuredText roles (":class:`Episodes`",
":meth:`at`"), which mkdocstrings renders as the role's text followed by the code span. The role
prefix means nothing to a reader of the HTML, so it is dropped, leaving the code span.
"""

import re

_ROLE = re.compile(r":(?:py:)?(?:class|meth|func|attr|data|mod|obj|exc|const):(?=<code>)")


def on_page_content(html, **kwargs):
    return _ROLE.sub("", html)
